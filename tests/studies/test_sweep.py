"""Tests of studies.sweep: resume after a kill, corrupt files redone, parallel == serial."""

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
from studies.sweep import LocalBackend, SerialBackend, Task, run_sweep

ROOT = Path(__file__).resolve().parents[2]


def slow_task(args: dict, progress) -> dict:
    """A deterministic stand-in for a training run: sleeps, reports progress, returns a number."""
    for _ in range(args["units"]):
        time.sleep(args["sleep"])
        progress(1)
    h = hashlib.sha256(f"{args['seed']}".encode()).hexdigest()
    return {"seed": args["seed"], "value": int(h[:8], 16) / 2**32, "pid": os.getpid()}


def _tasks(n: int = 6, sleep: float = 0.05) -> list[Task]:
    fn = "tests.studies.test_sweep:slow_task"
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
from studies.sweep import LocalBackend, run_sweep
from tests.studies.test_sweep import _tasks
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
        Task(t.key, "tests.studies.test_sweep:failing_task", t.args, t.units) for t in _tasks(3)
    ]
    with pytest.raises(RuntimeError, match="run 1 crashed"):
        run_sweep(tasks, tmp_path, SerialBackend(), show_progress=False)
    assert (tmp_path / "runs" / "run-00.json").exists()
    assert not (tmp_path / "runs" / "run-01.json").exists()
