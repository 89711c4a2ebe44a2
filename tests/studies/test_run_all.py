"""``plantsim run-all --jobs N``: stages side by side in dependency order, failures, the runners.

The scheduler is tested on stand-in stages (short sleeps that record when they ran, in threads of
:class:`~studies.run_all.InProcessRunner`); :class:`~studies.run_all.SubprocessRunner` on real
processes (``plantsim --version``, a bad preset, a sleep) — nothing is trained here.
"""

from __future__ import annotations

import _thread
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pytest

from plantsim.config import ConfigError, to_dict
from plantsim.errors import PlantsimError
from studies import cli
from studies.run_all import (
    InProcessRunner,
    Stage,
    StageFailed,
    SubprocessRunner,
    build_stages,
    check_jobs,
    run_all,
    runners,
)
from studies.run_all import command as ra
from studies.stages import STAGE_NAMES, STAGE_NEEDS
from studies.study import Study


class Recorder:
    """Stand-in stages: each sleeps, and records when it started and ended and how many stages
    were running at once."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.spans: dict[str, tuple[float, float]] = {}
        self.order: list[str] = []
        self.now = 0
        self.most = 0
        self.asked: dict[str, int] = {}

    def stage(
        self,
        name: str,
        seconds: float = 0.15,
        *,
        needs: tuple[str, ...] | None = None,
        fail: bool = False,
        done: bool = False,
        exclusive: bool = False,
        takes_workers: bool = False,
    ) -> Stage:
        def run() -> None:
            t0 = time.perf_counter()
            with self.lock:
                self.order.append(name)
                self.now += 1
                self.most = max(self.most, self.now)
            try:
                time.sleep(seconds)
                if fail:
                    raise RuntimeError(f"{name} broke")
            finally:
                with self.lock:
                    self.now -= 1
                    self.spans[name] = (t0, time.perf_counter())

        def finished() -> str | None:
            with self.lock:
                self.asked[name] = self.asked.get(name, 0) + 1
            return "results exist" if done else None

        return Stage(
            name, ("x", name), run, finished,
            needs=needs, exclusive=exclusive, takes_workers=takes_workers,
        )  # fmt: skip

    def paper(
        self, seconds: dict[str, float] | None = None, **kw: Iterable[str] | str
    ) -> list[Stage]:
        """The built-in stages' graph (:data:`STAGE_NEEDS`, ``timing`` exclusive)."""
        seconds = seconds or {}
        done = set(kw.get("done", ()))
        fail = kw.get("fail", "")
        return [
            self.stage(n, seconds.get(n, 0.15), needs=STAGE_NEEDS[n], fail=n == fail,
                       done=n in done, exclusive=n == "timing")
            for n in STAGE_NAMES
        ]  # fmt: skip


def _assert_needs_respected(rec: Recorder, stages: list[Stage]) -> None:
    for s in stages:
        if s.name not in rec.spans:
            continue
        start = rec.spans[s.name][0]
        for need in s.needs or ():
            if need in rec.spans:
                assert rec.spans[need][1] <= start, f"{s.name} started before {need} ended"


# -- the dependency graph -------------------------------------------------------------------------
def test_the_built_in_stages_carry_the_dependency_graph(tmp_path: Path) -> None:
    stages = {s.name: s for s in build_stages("quick", tmp_path)}
    assert list(stages) == list(STAGE_NAMES)
    assert stages["online-stability"].needs == ("sets", "offline-training")
    assert stages["online-robust"].needs == ("sets", "robust-agent")
    for name in ("offline-training", "sampling-efficiency", "robust-agent", "timing", "objectives"):
        assert stages[name].needs == ("sets",)
    assert set(stages["report"].needs or ()) == set(STAGE_NAMES) - {"report"}
    assert [n for n, s in stages.items() if s.exclusive] == ["timing"]
    assert {n for n, s in stages.items() if s.takes_workers} == {
        "offline-training", "sampling-efficiency", "robust-agent", "objectives"
    }  # fmt: skip
    # each of those commands really takes --workers (and the others do not)
    parser = cli.build_parser(lazy=False)
    for s in stages.values():
        argv = [*s.argv, "--workers", "1"]
        if s.takes_workers:
            assert parser.parse_args(argv).cfg__workers == 1
        else:
            with pytest.raises(SystemExit):
                parser.parse_args(argv)


@dataclass(frozen=True)
class _CountConfig:
    preset: str = "quick"
    """Preset name."""
    steps: int = 2
    """How far to count."""
    out: str = "results"
    """Results root."""


class _Count(Study):
    """A plugin study (registered in the test that uses it)."""

    name = "count-stage"
    help = "count to a number"
    config = _CountConfig
    presets = {"quick": {}, "default": {}, "paper": {}}
    needs = ("sets", "offline-training")

    def run(self, config: _CountConfig) -> Path:
        return self.folder(config)


def test_a_registered_study_is_a_stage_of_its_own(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from studies import stages, study

    monkeypatch.setattr(study, "_REGISTERED", dict(study._REGISTERED))
    built_in = stages.STAGE_NAMES
    assert "count-stage" not in built_in
    study.register_study(_Count)
    assert stages.STAGE_NAMES == (*built_in[:-1], "count-stage", "report")
    assert stages.STAGE_NEEDS["count-stage"] == ("sets", "offline-training")
    assert "count-stage" in stages.STAGE_NEEDS["report"]
    assert stages.stage_commands("quick")["count-stage"] == ["study", "count-stage", "--preset",
                                                             "quick"]  # fmt: skip
    built = {s.name: s for s in build_stages("quick", tmp_path)}
    count = built["count-stage"]
    assert count.argv == ("study", "count-stage", "--preset", "quick", "--out", str(tmp_path))
    assert count.needs == ("sets", "offline-training")
    assert not count.exclusive and not count.takes_workers
    assert count.finished() is None  # nothing written yet
    assert cli.build_parser().parse_args(list(count.argv)).study == "count-stage"


def test_stages_never_start_before_the_stages_they_need() -> None:
    rec = Recorder()
    # a slow offline-training and robust-agent: their dependents must wait for them
    slow = {"sets": 0.2, "offline-training": 0.5, "robust-agent": 0.4}
    stages = rec.paper(slow)
    lines: list[str] = []
    out = run_all(stages, jobs=3, echo=lines.append)
    assert [o.name for o in out] == list(STAGE_NAMES) and {o.status for o in out} == {"ran"}
    _assert_needs_respected(rec, stages)
    assert rec.order[0] == "sets" and rec.order[-1] == "report"
    assert 1 < rec.most <= 3
    # timing ran alone
    t0, t1 = rec.spans["timing"]
    for name, (s0, s1) in rec.spans.items():
        if name != "timing":
            assert s1 <= t0 or s0 >= t1, f"{name} ran beside timing"
    # one line when a stage starts, one when it ends
    assert sum("started" in line for line in lines) == len(STAGE_NAMES)
    assert sum(" done " in line for line in lines) == len(STAGE_NAMES)
    trained = next(i for i, x in enumerate(lines) if "offline-training" in x and " done " in x)
    assert any("online-stability" in x and "started" in x for x in lines[trained:])


def test_independent_stages_run_side_by_side_up_to_jobs() -> None:
    for jobs in (2, 3, 8):
        rec = Recorder()
        stages = [rec.stage(n, 0.3, needs=()) for n in "abc"]
        t0 = time.perf_counter()
        run_all(stages, jobs=jobs, echo=lambda _: None)
        assert rec.most == min(jobs, 3)
        a0, a1 = rec.spans["a"]
        assert rec.spans["b"][0] < a1  # b started while a ran
        if jobs >= 3:
            assert time.perf_counter() - t0 < 0.85  # not 0.9 s one after another
    rec = Recorder()
    run_all(rec.paper(), jobs=2, echo=lambda _: None)
    assert rec.most == 2


def test_jobs_1_runs_the_stages_in_their_order_as_before() -> None:
    rec = Recorder()
    lines: list[str] = []
    out = run_all(rec.paper({"offline-training": 0.05}), jobs=1, echo=lines.append)
    assert rec.order == list(STAGE_NAMES) and rec.most == 1
    assert [o.status for o in out] == ["ran"] * len(STAGE_NAMES)
    assert len(lines) == len(STAGE_NAMES) and not any("started" in line for line in lines)
    # stages without needs run one after another whatever jobs is
    rec = Recorder()
    run_all([rec.stage(n, 0.05) for n in "abcd"], jobs=4, echo=lambda _: None)
    assert rec.order == list("abcd") and rec.most == 1


def test_skipped_stages_count_as_done_and_force_runs_them() -> None:
    rec = Recorder()
    lines: list[str] = []
    skipped = {"offline-training", "robust-agent", "timing"}
    out = run_all(rec.paper(done=skipped), jobs=2, echo=lines.append)
    assert set(rec.order) == set(STAGE_NAMES) - skipped
    assert rec.asked == {n: 1 for n in STAGE_NAMES}  # each asked once, when it became ready
    assert {o.name for o in out if o.status == "skipped"} == skipped
    assert all("results exist" in line for line in lines if "skipped" in line)
    rec = Recorder()
    run_all(rec.paper(done=skipped), jobs=2, force=True, echo=lines.append)
    assert set(rec.order) == set(STAGE_NAMES)


# -- failures -------------------------------------------------------------------------------------
def test_a_failed_stage_starts_nothing_more_and_the_running_ones_finish() -> None:
    rec = Recorder()
    lines: list[str] = []
    # robust-agent fails while offline-training (started beside it) is still running
    stages = rec.paper(
        {"offline-training": 0.6, "robust-agent": 0.05},
        fail="robust-agent",
        done={"sampling-efficiency"},  # so that both start together
    )
    with pytest.raises(RuntimeError, match="robust-agent broke"):
        run_all(stages, jobs=2, echo=lines.append)
    t_fail = rec.spans["robust-agent"][1]
    assert "offline-training" in rec.spans  # it finished
    assert all(s0 <= t_fail for s0, _ in rec.spans.values())  # nothing started after the failure
    assert "online-robust" not in rec.order and "report" not in rec.order
    assert "online-stability" not in rec.order  # its input finished only after the failure
    failed = next(i for i, line in enumerate(lines) if "FAILED" in line)
    assert "robust-agent" in lines[failed] and "robust-agent broke" in lines[failed]
    assert "waiting for the running ones to finish: offline-training" in lines[failed + 1]
    assert any("offline-training" in line and " done " in line for line in lines[failed:])


def test_a_failed_stage_with_jobs_1_stops_the_run() -> None:
    rec = Recorder()
    lines: list[str] = []
    with pytest.raises(RuntimeError, match="online-stability broke"):
        run_all(rec.paper(fail="online-stability"), jobs=1, echo=lines.append)
    assert rec.order == list(STAGE_NAMES[: STAGE_NAMES.index("online-stability") + 1])
    assert "FAILED" in lines[-1]


# -- validation -----------------------------------------------------------------------------------
@pytest.mark.parametrize("jobs", [0, -2, 1.5, "2", True, None])
def test_jobs_must_be_a_whole_number_of_at_least_1(jobs: object) -> None:
    with pytest.raises(ConfigError, match=r"must be a whole number >= 1, got ") as e:
        run_all([], jobs=jobs)  # type: ignore[arg-type]
    assert repr(jobs) in str(e.value) and "cores" in str(e.value)
    assert isinstance(e.value, PlantsimError) and isinstance(e.value, ValueError)
    assert check_jobs(3) == 3


@pytest.mark.parametrize("text", ["0", "-1", "two", "1.5"])
def test_run_all_refuses_a_bad_jobs_option_naming_it(
    text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as e:
        cli.main(["run-all", "--jobs", text])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert (
        f"argument --jobs: expected a whole number >= 1 (stages run at once), got {text!r}" in err
    )
    assert cli.build_parser().parse_args(["run-all"]).jobs is None  # default: the cores


def test_needs_must_name_stages_listed_before() -> None:
    rec = Recorder()
    with pytest.raises(ConfigError, match=r"stage 'a' needs 'b', which is not a stage listed"):
        run_all([rec.stage("a", needs=("b",)), rec.stage("b", needs=())], jobs=2)
    with pytest.raises(ConfigError, match="listed twice"):
        run_all([rec.stage("a"), rec.stage("a")])
    assert rec.order == []


# -- worker share ---------------------------------------------------------------------------------
class WorkersSeen(InProcessRunner):
    def __init__(self) -> None:
        self.seen: dict[str, int | None] = {}

    def run(self, stage: Stage, workers: int | None) -> None:
        self.seen[stage.name] = workers
        stage.run()


def test_stages_side_by_side_share_the_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    rec = Recorder()
    stages = [
        rec.stage("a", 0.2, needs=(), takes_workers=True),
        rec.stage("b", 0.2, needs=(), takes_workers=True),
        rec.stage("c", 0.05, needs=("a", "b"), takes_workers=True),
    ]
    lines: list[str] = []
    runner = WorkersSeen()
    run_all(stages, jobs=2, runner=runner, cores=4, echo=lines.append)
    assert runner.seen == {"a": 2, "b": 2, "c": None}  # alone: its own default (one per core)
    assert any("plantsim x a --workers 2" in line for line in lines)
    runner = WorkersSeen()
    run_all(stages, jobs=4, runner=runner, cores=2, echo=lambda _: None)
    assert runner.seen == {"a": 1, "b": 1, "c": 2}  # 2 usable cores of 4
    runner = WorkersSeen()
    run_all(stages, jobs=1, runner=runner, cores=4, echo=lambda _: None)
    assert runner.seen == {"a": None, "b": None, "c": None}


def test_a_stage_is_finished_whatever_workers_its_results_record(tmp_path: Path) -> None:
    from plantsim.io import seal, write_json_atomic

    stage = {s.name: s for s in build_stages("quick", tmp_path)}["offline-training"]
    found = ra._config_of(stage.argv)
    assert found is not None
    cfg, path = found
    assert stage.finished() is None
    write_json_atomic(path, seal({"config": {**to_dict(cfg), "workers": 1}}))
    assert "results for this config exist" in (stage.finished() or "")
    write_json_atomic(path, seal({"config": {**to_dict(cfg), "workers": 1, "runs": 3}}))
    assert stage.finished() is None


# -- the stage processes --------------------------------------------------------------------------
def _cmd(name: str, *argv: str) -> Stage:
    def run() -> None:
        raise AssertionError("a subprocess stage is not run in this process")

    return Stage(name, tuple(argv), run, lambda: None, needs=())


def test_subprocess_runner_logs_each_stage_and_names_a_failure(tmp_path: Path) -> None:
    runner = SubprocessRunner(tmp_path / "logs")
    runner.run(_cmd("version", "--version"), None)
    log = (tmp_path / "logs" / "version.log").read_text()
    assert log.startswith("$ plantsim --version\n") and "plantsim " in log.splitlines()[1]
    with pytest.raises(StageFailed) as e:
        runner.run(_cmd("bad", "report", "--preset", "huge"), None)
    msg = str(e.value)
    assert "`plantsim report --preset huge` exited with status 2" in msg
    assert "invalid choice: 'huge'" in msg and str(tmp_path / "logs" / "bad.log") in msg
    assert any("invalid choice" in line for line in e.value.tail)


def test_subprocess_runner_without_logs_writes_to_the_terminal(
    capfd: pytest.CaptureFixture[str],
) -> None:
    SubprocessRunner(None).run(_cmd("version", "--version"), 3)  # takes no workers: none added
    from plantsim import __version__

    assert f"plantsim {__version__}" in capfd.readouterr().out


class Sleeping(SubprocessRunner):
    """Stage processes that sleep (``ignore_int``: and ignore SIGINT), their Popen kept."""

    def __init__(self, *args: object, ignore_int: bool = False, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self.ignore_int = ignore_int
        self.started: list[subprocess.Popen[bytes]] = []

    def command(self, args: object) -> list[str]:
        code = "import signal, time\n"
        if self.ignore_int:
            code += "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        return [sys.executable, "-c", code + "time.sleep(60)"]

    def run(self, stage: Stage, workers: int | None) -> None:
        threading.Thread(target=self._keep, args=(stage.name,), daemon=True).start()
        super().run(stage, workers)

    def _keep(self, name: str) -> None:
        for _ in range(200):
            with self._lock:
                p = self._procs.get(name)
            if p is not None:
                self.started.append(p)
                return
            time.sleep(0.02)


@pytest.mark.parametrize("ignore_int", [False, True])
def test_ctrl_c_stops_every_stage_process(tmp_path: Path, ignore_int: bool) -> None:
    runner = Sleeping(tmp_path, grace=(0.2, 1.0, 1.0), ignore_int=ignore_int)
    stages = [_cmd("a", "a"), _cmd("b", "b"), _cmd("c", "c")]
    lines: list[str] = []
    timer = threading.Timer(1.5, _thread.interrupt_main)  # Ctrl-C reaches run-all
    timer.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(KeyboardInterrupt):
            run_all(stages, jobs=2, runner=runner, echo=lines.append)
    finally:
        timer.cancel()
    assert time.perf_counter() - t0 < 15
    assert len(runner.started) == 2  # c never started
    assert all(p.poll() is not None for p in runner.started)  # no process left behind
    assert sum("interrupted" in line for line in lines) == 2
    assert not any(line.startswith("[3/3]") and "started" in line for line in lines)


def test_a_stage_process_ends_when_run_all_goes_away() -> None:
    code = "from plantsim.sweep import die_with_parent; import time\n"
    code += "die_with_parent(-1)\ntime.sleep(30)"
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code], timeout=20)
    assert done.returncode == 1 and time.perf_counter() - t0 < 15
    # and each stage process is told which process to watch
    env = subprocess.run(
        [sys.executable, "-c", "import os; print(os.environ['PLANTSIM_RUN_ALL_PARENT'])"],
        env={**os.environ, runners._PARENT_ENV: str(os.getpid())},
        capture_output=True,
        text=True,
    )
    assert env.stdout.strip() == str(os.getpid())


def test_the_command_runs_stages_side_by_side_with_logs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    stages = [_cmd("one", "--version"), _cmd("two", "--version")]
    monkeypatch.setattr(ra, "build_stages", lambda *a, **k: stages)
    root = tmp_path / "res"
    assert cli.main(["run-all", "--out", str(root), "--jobs", "2"]) == 0
    out = capsys.readouterr().out
    assert "up to 2 at a time" in out and "run-all: 2 stages in" in out
    assert sum("started" in line for line in out.splitlines()) == 2
    for name in ("one", "two"):
        assert "plantsim" in (root / "run-all" / "quick" / f"{name}.log").read_text()
    stages.append(_cmd("bad", "report", "--preset", "huge"))
    assert cli.main(["run-all", "--results", str(root), "--jobs", "2"]) == 1  # --out's alias
    captured = capsys.readouterr()
    assert "FAILED" in captured.out and "| " in captured.out  # the log's last lines
    rerun = f"plantsim run-all --preset quick --out {root} --jobs 2"
    assert "run-all: stopped" in captured.err and f"rerun `{rerun}` to resume" in captured.err


def test_the_rerun_hint_repeats_the_options_given_but_force() -> None:
    parser = cli.build_parser()
    args = parser.parse_args(["run-all"])
    assert ra.rerun_command(args) == "plantsim run-all --preset quick"
    argv = ["run-all", "--preset", "default", "--results", "my results", "--sets-preset", "quick"]
    args = parser.parse_args([*argv, "--jobs", "3", "--force"])
    assert ra.rerun_command(args) == (
        "plantsim run-all --preset default --out 'my results' --sets-preset quick --jobs 3"
    )


def test_an_edited_results_file_does_not_count_as_finished(tmp_path: Path) -> None:
    from plantsim.io import seal, write_json_atomic

    stage = {s.name: s for s in build_stages("quick", tmp_path)}["offline-training"]
    cfg, path = ra._config_of(stage.argv)  # type: ignore[misc]
    write_json_atomic(path, {**seal({"config": to_dict(cfg)}), "best": 0.0})
    assert stage.finished() is None
