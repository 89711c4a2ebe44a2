"""Tests of plantsim.sweep: resume after a kill, corrupt files redone, parallel == serial."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from plantsim.config import ConfigError
from plantsim.sweep import LocalBackend, SerialBackend, Task, run_sweep

ROOT = Path(__file__).resolve().parents[2]


def slow_task(args: dict, progress) -> dict:
    """A deterministic stand-in for a training run: sleeps, reports progress, returns a number."""
    for _ in range(args["units"]):
        time.sleep(args["sleep"])
        progress(1)
    h = hashlib.sha256(f"{args['seed']}".encode()).hexdigest()
    return {"seed": args["seed"], "value": int(h[:8], 16) / 2**32, "pid": os.getpid()}


def _tasks(n: int = 6, sleep: float = 0.05) -> list[Task]:
    fn = "tests.plantsim.test_sweep:slow_task"
    return [Task(f"run-{i:02d}", fn, {"seed": i, "units": 4, "sleep": sleep}, 4) for i in range(n)]


def _values(results: dict) -> dict:
    return {k: v["value"] for k, v in results.items()}


def test_rerun_skips_finished_runs(tmp_path: Path) -> None:
    first = run_sweep(_tasks(), tmp_path, SerialBackend(), show_progress=False)
    assert len(first.ran) == 6 and not first.skipped
    again = run_sweep(_tasks(), tmp_path, SerialBackend(), show_progress=False)
    assert again.ran == [] and len(again.skipped) == 6
    assert _values(again.results) == _values(first.results)


def test_parallel_equals_serial(tmp_path: Path) -> None:
    par = run_sweep(_tasks(4), tmp_path / "p", LocalBackend(2), show_progress=False)
    ser = run_sweep(_tasks(4), tmp_path / "s", SerialBackend(), show_progress=False)
    assert _values(par.results) == _values(ser.results)
    assert list(par.results) == [t.key for t in _tasks(4)]  # in task order, not finish order


def test_corrupt_partial_or_foreign_file_is_redone(tmp_path: Path) -> None:
    run_sweep(_tasks(3), tmp_path, SerialBackend(), show_progress=False)
    runs = tmp_path / "runs"
    (runs / "run-00.json").write_text('{"format": 1, "key": "run-00", "res')  # truncated
    (runs / "run-01.json").write_text('{"format": 1, "key": "run-01"}')  # no result
    text = (runs / "run-02.json").read_text().replace('"seed": 2', '"seed": 7')
    (runs / "run-02.json").write_text(text)  # digest no longer matches the task
    tasks = _tasks(3)
    s = run_sweep(tasks, tmp_path, SerialBackend(), show_progress=False)
    assert sorted(s.ran) == ["run-00", "run-01", "run-02"] and not s.skipped
    assert "not valid JSON" in s.redone["run-00"]
    assert "not a complete result" in s.redone["run-01"]
    assert "edited" in s.redone["run-02"]
    ref = run_sweep(tasks, tmp_path / "ref", SerialBackend(), show_progress=False)
    assert _values(s.results) == _values(ref.results)


def test_changed_arguments_redo_the_run(tmp_path: Path) -> None:
    run_sweep(_tasks(2), tmp_path, SerialBackend(), show_progress=False)
    changed = [
        Task(t.key, t.fn, {**t.args, "seed": 10 + i}, t.units) for i, t in enumerate(_tasks(2))
    ]
    s = run_sweep(changed, tmp_path, SerialBackend(), show_progress=False)
    assert sorted(s.ran) == ["run-00", "run-01"]
    assert all("different task" in why for why in s.redone.values())


def test_duplicate_or_bad_keys() -> None:
    t = _tasks(1)[0]
    with pytest.raises(ConfigError, match="unique"):
        run_sweep([t, t], "/nonexistent-never-created", SerialBackend())
    with pytest.raises(ConfigError, match="relative path"):
        Task("../escape", t.fn, {})


_DRIVER = """
import sys
from plantsim.sweep import LocalBackend, run_sweep
from tests.plantsim.test_sweep import _tasks
run_sweep(_tasks(6, sleep=0.15), sys.argv[1], LocalBackend(2), show_progress=False)
"""


@pytest.mark.slow
def test_killed_sweep_resumes_without_redoing_finished_runs(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", _DRIVER, str(tmp_path)], cwd=ROOT, env=env, start_new_session=True
    )
    runs = tmp_path / "runs"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if len(list(runs.glob("run-*.json"))) >= 2:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, mid-sweep
    proc.wait()
    finished = {p.name: p.stat().st_mtime_ns for p in runs.glob("run-*.json")}
    assert 2 <= len(finished) < 6, finished

    resumed = run_sweep(_tasks(6, sleep=0.15), tmp_path, SerialBackend(), show_progress=False)
    assert sorted(resumed.skipped) == sorted(n.removesuffix(".json") for n in finished)
    assert len(resumed.ran) == 6 - len(finished)
    for name, mtime in finished.items():  # not rewritten
        assert (runs / name).stat().st_mtime_ns == mtime
    fresh = run_sweep(
        _tasks(6, sleep=0.0), tmp_path / "fresh", SerialBackend(), show_progress=False
    )
    assert _values(resumed.results) == _values(fresh.results)


def failing_task(args: dict, progress) -> dict:
    """Fails for one seed (a run that crashes)."""
    if args["seed"] == 1:
        raise RuntimeError("run 1 crashed")
    return slow_task(args, progress)


def test_a_failing_run_raises_and_the_others_keep_their_results(tmp_path: Path) -> None:
    tasks = [
        Task(t.key, "tests.plantsim.test_sweep:failing_task", t.args, t.units) for t in _tasks(3)
    ]
    with pytest.raises(RuntimeError, match="run 1 crashed"):
        run_sweep(tasks, tmp_path, SerialBackend(), show_progress=False)
    assert (tmp_path / "runs" / "run-00.json").exists()
    assert not (tmp_path / "runs" / "run-01.json").exists()


# -- robustness that new users hit ----------------------------------------------------------------
def pid_task(args: dict, progress) -> dict:
    """Writes this worker's pid to ``args["dir"]``, then sleeps ``args["units"]`` x 0.1 s."""
    Path(args["dir"], f"pid-{args['seed']}").write_text(str(os.getpid()))
    for _ in range(args["units"]):
        time.sleep(0.1)
        progress(1)
    return {"seed": args["seed"], "pid": os.getpid()}


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"  # a zombie has finished


def _wait_for(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


_PID_DRIVER = """
import sys
from plantsim.sweep import LocalBackend, Task, run_sweep
units = [int(u) for u in sys.argv[2].split(",")]
tasks = [Task(f"run-{i}", "tests.plantsim.test_sweep:pid_task",
              {"seed": i, "units": u, "dir": sys.argv[1]}, u) for i, u in enumerate(units)]
run_sweep(tasks, sys.argv[1], LocalBackend(2), show_progress=False, desc="demo")
"""


def _start_driver(tmp_path: Path, units: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-c", _PID_DRIVER, str(tmp_path), units],
        cwd=ROOT,
        env=env,
        start_new_session=True,
        stderr=subprocess.PIPE,
        text=True,
    )


def _pids(tmp_path: Path, seeds: list[int]) -> list[int]:
    return [int((tmp_path / f"pid-{s}").read_text()) for s in seeds]


@pytest.mark.slow
def test_killing_the_driver_stops_its_workers(tmp_path: Path) -> None:
    proc = _start_driver(tmp_path, "600,600")  # two 60-s runs
    try:
        assert _wait_for(lambda: all((tmp_path / f"pid-{s}").exists() for s in (0, 1)), 60)
        workers = _pids(tmp_path, [0, 1])
        os.kill(proc.pid, signal.SIGKILL)  # the driver only, as an OOM kill or a lost ssh would
        proc.wait()
        assert _wait_for(lambda: not any(_alive(p) for p in workers), 5), "orphaned workers"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.stderr.close()


@pytest.mark.slow
def test_ctrl_c_ends_with_one_line_saying_what_to_rerun(tmp_path: Path) -> None:
    proc = _start_driver(tmp_path, "2,2,600,600")
    try:
        runs = tmp_path / "runs"
        assert _wait_for(lambda: all((tmp_path / f"pid-{s}").exists() for s in (2, 3)), 60)
        # the driver writes a result within its 0.2-s poll of the worker's return
        assert _wait_for(lambda: all((runs / f"run-{i}.json").exists() for i in (0, 1)), 10)
        workers = _pids(tmp_path, [2, 3])
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the driver and its workers
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "interrupted; 2/4 tasks finished" in lines[0] and "run-2, run-3" in lines[0]
    assert "Rerun the same command" in lines[0]
    assert not any(_alive(p) for p in workers)
    assert not (runs / "run-2.json").exists()


def test_progress_is_one_line_per_task_when_stderr_is_not_a_terminal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_sweep(_tasks(3, sleep=0.05), tmp_path, SerialBackend(), desc="demo")
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert lines[0] == "demo: 0/3 tasks already done, 3 to run"
    assert [ln.split(";")[0] for ln in lines[1:]] == [f"demo: finished run-0{i}" for i in range(3)]
    assert "100.0% (12/12 units), 3/3 tasks done" in lines[-1]


_MOVABLE = """
from plantsim.sweep import sweep_task

@sweep_task("tests/stable-name-task")
def stable(args, progress):
    progress(1)
    return {"twice": 2 * args["seed"]}
"""

_MOVE_DRIVER = """
import importlib, json, sys
importlib.import_module(sys.argv[2])
from plantsim.sweep import SerialBackend, Task, run_sweep
tasks = [Task(f"run-{i}", "tests/stable-name-task", {"seed": i}) for i in range(3)]
s = run_sweep(tasks, sys.argv[1], SerialBackend(), show_progress=False)
print(json.dumps({"ran": s.ran, "skipped": s.skipped, "results": s.results}))
"""


@pytest.mark.slow
def test_a_registered_task_function_can_move_without_invalidating_runs(tmp_path: Path) -> None:
    import json

    code = tmp_path / "code"
    code.mkdir()
    (code / "old_place.py").write_text(_MOVABLE)
    (code / "new_place.py").write_text(_MOVABLE)  # the same function, moved
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(code), str(ROOT)])}

    def sweep(module: str) -> dict:
        out = subprocess.run(
            [sys.executable, "-c", _MOVE_DRIVER, str(tmp_path / "sweep"), module],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        return json.loads(out.stdout)

    first = sweep("old_place")
    assert first["ran"] == ["run-0", "run-1", "run-2"]
    moved = sweep("new_place")
    assert moved["ran"] == [] and moved["skipped"] == first["ran"]
    assert moved["results"] == first["results"] == {f"run-{i}": {"twice": 2 * i} for i in range(3)}


def test_sweep_task_names_are_checked() -> None:
    from plantsim.sweep import sweep_task

    with pytest.raises(ConfigError, match="taken by"):
        sweep_task("tests/stable-name-task-2")(slow_task)
        sweep_task("tests/stable-name-task-2")(failing_task)
    with pytest.raises(ConfigError, match="non-empty string"):
        sweep_task("")
    with pytest.raises(ConfigError, match="not registered"):
        run_sweep([Task("a", "no-such-registered-name", {})], "/tmp/never", SerialBackend())


def path_task(args: dict, progress) -> dict:
    """Reads a number from a file inside the sweep folder."""
    progress(1)
    return {"value": float(Path(args["data"]).read_text()) + args["seed"]}


def _path_tasks(folder: Path) -> list[Task]:
    fn = "tests.plantsim.test_sweep:path_task"
    return [Task(f"run-{i}", fn, {"seed": i, "data": str(folder / "data.txt")}) for i in range(3)]


def test_a_copied_or_moved_results_folder_is_still_recognized(tmp_path: Path) -> None:
    import shutil

    a = tmp_path / "here" / "study"
    a.mkdir(parents=True)
    (a / "data.txt").write_text("0.5")
    first = run_sweep(_path_tasks(a), a, SerialBackend(), show_progress=False)
    assert len(first.ran) == 3
    b = tmp_path / "elsewhere" / "copy"
    shutil.copytree(a, b)
    again = run_sweep(_path_tasks(b), b, SerialBackend(), show_progress=False)
    assert again.ran == [] and len(again.skipped) == 3
    assert again.results == first.results
    # relative paths (as the studies pass them) are the same files
    rel = Path(os.path.relpath(b, Path.cwd()))
    assert run_sweep(_path_tasks(rel), rel, SerialBackend(), show_progress=False).ran == []
    # a path outside the sweep folder is part of the digest as written
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "data.txt").write_text("0.5")
    moved_input = run_sweep(_path_tasks(outside), b, SerialBackend(), show_progress=False)
    assert len(moved_input.ran) == 3


def test_concurrent_saves_into_one_agent_folder_all_succeed(tmp_path: Path) -> None:
    import threading

    from controllers.ppo import CISPPO
    from controllers.ppo_config import PPOConfig
    from plantsim.cstr import CSTR_SPEC

    agent = CISPPO(None, CSTR_SPEC, PPOConfig(seed=0))
    errors: list[str] = []

    def save_many() -> None:
        for _ in range(8):  # with one fixed temp name, ~40% of such saves failed
            try:
                agent.save(tmp_path / "agent")
            except Exception as e:  # noqa: BLE001 - count every failure
                errors.append(repr(e))

    threads = [threading.Thread(target=save_many) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    loaded = CISPPO.load(tmp_path / "agent", CSTR_SPEC)
    assert loaded.parameters_digest() == agent.parameters_digest()
    assert not list((tmp_path / "agent").glob(".*"))  # no temp files left behind


# -- Ray ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_2cpus():
    """A local Ray instance on 2 CPUs; skips, with the reason, without Ray or if it cannot start."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'plantsim[ray]')")
    from plantsim.sweep import RayBackend

    backend = RayBackend(2, runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
    try:
        backend._init(ray)
    except Exception as e:  # noqa: BLE001 - any start-up failure is a reason to skip
        pytest.skip(f"a local Ray instance cannot start here: {e}")
    yield backend
    ray.shutdown()


@pytest.mark.slow
def test_ray_backend_equals_serial_and_resumes(tmp_path: Path, ray_2cpus) -> None:
    from plantsim.sweep import Job

    par = run_sweep(_tasks(4), tmp_path / "r", ray_2cpus, show_progress=False)
    ser = run_sweep(_tasks(4), tmp_path / "s", SerialBackend(), show_progress=False)
    assert _values(par.results) == _values(ser.results)
    assert list(par.results) == [t.key for t in _tasks(4)]
    assert len({r["pid"] for r in par.results.values()} - {os.getpid()}) >= 1  # in Ray workers
    (tmp_path / "r" / "runs" / "run-02.json").unlink()
    again = run_sweep(_tasks(4), tmp_path / "r", ray_2cpus, show_progress=False)
    assert again.ran == ["run-02"] and sorted(again.skipped) == ["run-00", "run-01", "run-03"]
    assert _values(again.results) == _values(ser.results)
    # progress reaches the driver: every unit of every task
    units: list[int] = []
    jobs = [Job(t, str(tmp_path / f"{t.key}.json"), t.fn, t.digest, t.args) for t in _tasks(2)]
    records = dict((j.task.key, r) for j, r in ray_2cpus.run(jobs, units.append))
    assert sum(units) == 8 and set(records) == {"run-00", "run-01"}


@pytest.mark.slow
def test_ray_backend_reports_a_failed_run(tmp_path: Path, ray_2cpus) -> None:
    tasks = [
        Task(t.key, "tests.plantsim.test_sweep:failing_task", t.args, t.units) for t in _tasks(3)
    ]
    with pytest.raises(RuntimeError, match="run 1 crashed"):
        run_sweep(tasks, tmp_path, ray_2cpus, show_progress=False)


def test_backend_choice_is_checked() -> None:
    from plantsim.sweep import RayBackend, configure_backend, make_backend

    with pytest.raises(ConfigError, match="choose one of: local, ray"):
        configure_backend("dask")
    with pytest.raises(ConfigError, match="needs backend 'ray'"):
        configure_backend("local", "ray://head:10001")
    try:
        configure_backend("ray", "auto")
        b = make_backend(3)
        assert isinstance(b, RayBackend) and b.address == "auto"
    finally:
        configure_backend("local")
    assert isinstance(make_backend(2), LocalBackend) and make_backend(2).workers == 2


def stateful_task(args: dict, progress) -> dict:
    """Counts to ``units``, saving its count at every step; crashes at 3 while ``crash`` exists."""
    from plantsim.sweep import load_task_state, save_task_state

    start = load_task_state() or 0
    for i in range(start, args["units"]):
        if i == 3 and Path(args["crash"]).exists():
            raise RuntimeError("killed at 3")
        progress(1)
        save_task_state(i + 1)
    return {"seed": args["seed"], "resumed_from": start}


def test_a_task_continues_from_the_state_it_saved_before_a_crash(tmp_path: Path) -> None:
    from plantsim.sweep import load_task_state, save_task_state

    crash = tmp_path / "crash"
    crash.touch()
    tasks = [
        Task(f"g/run-{i}", "tests.plantsim.test_sweep:stateful_task",
             {"seed": i, "units": 6, "crash": str(crash)}, 6)
        for i in range(2)
    ]  # fmt: skip
    with pytest.raises(RuntimeError, match="killed at 3"):
        run_sweep(tasks, tmp_path, SerialBackend(), show_progress=False)
    partial = tmp_path / "runs" / ".partial" / "g"
    assert (partial / "run-0.state.json").exists()  # the state: JSON + one .npz, no pickle
    assert len(list(partial.glob("run-0.state.*.npz"))) == 1  # older arrays deleted
    crash.unlink()
    s = run_sweep(tasks, tmp_path, SerialBackend(), show_progress=False)
    assert s.results["g/run-0"]["resumed_from"] == 3 and s.results["g/run-1"]["resumed_from"] == 0
    assert not [p for p in partial.parent.rglob("*") if p.is_file()]  # deleted once done
    assert save_task_state(1) is False and load_task_state() is None  # outside a task


def test_a_failing_run_in_a_worker_raises_after_the_runs_in_flight(tmp_path: Path) -> None:
    tasks = [
        Task(t.key, "tests.plantsim.test_sweep:failing_task", t.args, t.units) for t in _tasks(2)
    ]
    with pytest.raises(RuntimeError, match="run 1 crashed"):
        run_sweep(tasks, tmp_path, LocalBackend(2), show_progress=False)
    assert (tmp_path / "runs" / "run-00.json").exists()  # was in flight: finished and kept
    assert not (tmp_path / "runs" / "run-01.json").exists()


def test_importing_the_sweep_imports_no_backend_or_trainer() -> None:
    """Ray is imported only when the ray backend runs; torch only in a worker."""
    code = "import sys, plantsim.sweep; print(sorted({m.split('.')[0] for m in sys.modules}))"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    loaded = set(eval(out.stdout.strip().splitlines()[-1]))
    assert not loaded & {"ray", "torch", "stable_baselines3", "casadi", "controllers", "studies"}
