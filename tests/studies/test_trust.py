"""What a results folder may hold without harm: no file in it runs code, edited results are redone,
one study per folder at a time.

Payloads are real: a pickle whose ``__reduce__`` creates a marker file when unpickled (checked
first, so each test can fail). The safe set is a TEST FIXTURE (``tests.standins.band_polytope``),
not the paper's CIS.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th

from plantsim.config import ConfigError, from_dict
from plantsim.io import read_json, write_json_atomic
from plantsim.sweep import (
    Job,
    SerialBackend,
    Task,
    check_sealed,
    content_sha256,
    run_sweep,
    save_task_state,
)
from studies import cli, offline_training
from studies.lock import FolderLockedError, folder_lock, lock_holder
from studies.offline_training import OfflineTrainingConfig
from studies.study import study_entries
from tests.standins import band_polytope

ROOT = Path(__file__).resolve().parents[2]
STATEFUL = "tests.plantsim.test_sweep:stateful_task"


class _Payload:
    """Unpickled, it creates the file ``marker`` (``open(marker, "w")``)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple:
        return (open, (self.marker, "w"))


def _pickle(marker: Path) -> bytes:
    return pickle.dumps(_Payload(marker))


def _object_npz(marker: Path) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, a0=np.array([_Payload(marker), 1], dtype=object))  # pickled inside the .npz
    return buf.getvalue()


def test_the_payloads_do_run_when_unpickled(tmp_path: Path) -> None:
    # the control: what every test below shows is *not* done to these files
    pickle.loads(_pickle(tmp_path / "a"))  # noqa: S301 - on purpose
    assert (tmp_path / "a").exists()
    np.load(io.BytesIO(_object_npz(tmp_path / "b")), allow_pickle=True)["a0"]
    assert (tmp_path / "b").exists()


def _state_doc(folder: Path, task: Task, npz: bytes, state: object) -> None:
    """Plant a state document for ``task`` (right key, digest and SHA-256) naming ``npz``."""
    sha = hashlib.sha256(npz).hexdigest()
    partial = folder / "runs" / ".partial" / f"{task.key}.state.json"
    name = f"{partial.stem}.{sha[:16]}.npz"
    partial.parent.mkdir(parents=True, exist_ok=True)
    (partial.parent / name).write_bytes(npz)
    doc = {
        "format": 1,
        "key": task.key,
        "digest": task.digest_in(folder),
        "arrays": {"file": name, "sha256": sha},
        "state": state,
    }
    partial.write_text(json.dumps(doc))


def _stateful(tmp_path: Path) -> Task:
    args = {"seed": 0, "units": 4, "crash": str(tmp_path / "no-crash")}
    return Task("g/run-0", STATEFUL, args, 4)


def test_no_planted_file_runs_code_in_a_sweep(tmp_path: Path, capsys) -> None:
    marker, task = tmp_path / "marker", _stateful(tmp_path)
    runs = tmp_path / "runs"
    (runs / "g").mkdir(parents=True)
    (runs / ".partial" / "g").mkdir(parents=True)
    (runs / ".partial" / "g" / "run-0.pkl").write_bytes(_pickle(marker))  # the old name
    (runs / ".partial" / "g" / "run-0.state.json").write_bytes(_pickle(marker))  # the new one
    (runs / "g" / "run-0.json").write_bytes(_pickle(marker))  # a result file
    s = run_sweep([task], tmp_path, SerialBackend(), show_progress=False)
    assert not marker.exists()
    assert s.results["g/run-0"]["resumed_from"] == 0 and s.ran == ["g/run-0"]  # from its start
    err = capsys.readouterr().err
    assert f"ignoring {runs / '.partial' / 'g' / 'run-0.pkl'}: a pickled task state" in err
    assert f"ignoring the saved state {runs / '.partial' / 'g' / 'run-0.state.json'}" in err
    assert f"redoing g/run-0: {runs / 'g' / 'run-0.json'} is not a UTF-8 text file" in err
    assert not list((runs / ".partial").rglob("*.*"))  # the task finished: its state is gone

    # a well-formed document (right task, digest and SHA-256) naming an .npz with an object array
    (runs / "g" / "run-0.json").unlink()
    _state_doc(tmp_path, task, _object_npz(marker), {"__array__": "a0"})
    s = run_sweep([task], tmp_path, SerialBackend(), show_progress=False)
    assert not marker.exists()
    assert s.results["g/run-0"]["resumed_from"] == 0
    assert "cannot be read without pickle" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("why", "plant"),
    [
        ("another task", lambda doc: {**doc, "digest": "0" * 64}),
        ("does not match its SHA-256", lambda doc: {**doc, "arrays": {**doc["arrays"]}}),
        ("another form", lambda doc: {**doc, "arrays": {**doc["arrays"], "file": "../x.npz"}}),
        ("names no array", lambda doc: {**doc, "state": {"__array__": "a9"}}),
        ("format", lambda doc: {**doc, "format": 0}),
    ],
)
def test_a_malformed_state_is_refused_and_the_task_starts_over(
    tmp_path: Path, capsys, why: str, plant
) -> None:
    task = _stateful(tmp_path)
    buf = io.BytesIO()
    np.savez(buf, a0=np.arange(3))
    _state_doc(tmp_path, task, buf.getvalue(), 3)
    doc_path = tmp_path / "runs" / ".partial" / "g" / "run-0.state.json"
    doc = plant(json.loads(doc_path.read_text()))
    doc_path.write_text(json.dumps(doc))
    if why == "does not match its SHA-256":  # the arrays file changed after the document
        npz = doc_path.parent / doc["arrays"]["file"]
        npz.write_bytes(npz.read_bytes() + b"\0")
    s = run_sweep([task], tmp_path, SerialBackend(), show_progress=False)
    assert s.results["g/run-0"]["resumed_from"] == 0
    line = [x for x in capsys.readouterr().err.splitlines() if "ignoring the saved state" in x]
    assert len(line) == 1 and str(doc_path) in line[0] and why in line[0]
    # the control: the same document, untouched, is used
    _state_doc(tmp_path, task, buf.getvalue(), 3)
    (tmp_path / "runs" / "g" / "run-0.json").unlink()
    assert (
        run_sweep([task], tmp_path, SerialBackend(), show_progress=False).results["g/run-0"][
            "resumed_from"
        ]
        == 3
    )


def test_a_state_holds_only_data(tmp_path: Path) -> None:
    from plantsim.sweep.tasks import _CURRENT

    task = _stateful(tmp_path)
    job = Job(task, str(tmp_path / "r.json"), task.fn, task.digest, task.args, str(tmp_path / "s"))
    token = _CURRENT.set(job)
    try:
        with pytest.raises(TypeError, match=r"state\['x'\]: a _Payload cannot be saved"):
            save_task_state({"x": _Payload(tmp_path / "m")})
        with pytest.raises(TypeError, match="dtype object"):
            save_task_state([np.array([None], dtype=object)])
        assert save_task_state({"a": (1, 2.5, None), "b": np.arange(4, dtype=np.uint8)})
        doc = json.loads((tmp_path / "s").read_text())
        assert doc["state"] == {"a": [1, 2.5, None], "b": {"__array__": "a0"}}
    finally:
        _CURRENT.reset(token)


# -- the trainer's snapshot, through the file format ---------------------------------------------
def _round_trip(tmp_path: Path, state: object) -> object:
    """``state`` written by save_task_state and read back by load_task_state."""
    from plantsim.sweep import load_task_state
    from plantsim.sweep.tasks import _CURRENT

    task = _stateful(tmp_path)
    job = Job(task, str(tmp_path / "r.json"), task.fn, task.digest, task.args, str(tmp_path / "s"))
    token = _CURRENT.set(job)
    try:
        assert save_task_state(state)
        return load_task_state()
    finally:
        _CURRENT.reset(token)


def test_a_snapshot_read_back_from_its_files_continues_the_run_exactly(tmp_path: Path) -> None:
    from tests.controllers.test_batched_ppo import _trainer

    th.set_num_threads(1)
    whole = _trainer([5, 6])
    whole.train(8)
    first = _trainer([5, 6])
    first.train(4)
    snap = _round_trip(tmp_path, first.snapshot())
    assert not list(tmp_path.glob("*.pkl"))
    resumed = _trainer([5, 6])
    resumed.restore(snap)
    resumed.train(4)
    assert [resumed.parameters_digest(j) for j in range(2)] == [
        whole.parameters_digest(j) for j in range(2)
    ]
    assert resumed.episode_scores == whole.episode_scores


@pytest.mark.parametrize(
    ("entry", "edit"),
    [
        ("'flat'", lambda s: s.update(flat=s["flat"][:-1])),
        ("'flat'", lambda s: s.update(flat=s["flat"].astype(np.float64))),
        ("gens[1]", lambda s: s["gens"].__setitem__(1, s["gens"][1][:10])),
        ("perm[0]", lambda s: s["perm"][0].update(bit_generator="PCG64")),
        ("'steps'", lambda s: s["adam"].update(steps="4")),
        ("'started'", lambda s: s["counts"].update(started=1)),
        ("scores[0]", lambda s: s["scores"].__setitem__(0, ["x"])),
        ("'rng'", lambda s: s["env"][0]["samplers"][0]["rng"].update(bit_generator="Evil")),
        ("'rng'", lambda s: s["env"][0]["samplers"][0]["rng"].update(state="x")),
        ("'obs'", lambda s: s["last"].update(obs=s["last"]["obs"][:, :1])),
        ("'scales'", lambda s: s.pop("scales")),
    ],
)
def test_a_snapshot_of_another_form_is_refused_before_anything_changes(
    tmp_path: Path, entry: str, edit
) -> None:
    from tests.controllers.test_batched_ppo import _trainer

    th.set_num_threads(1)
    first = _trainer([5, 6])
    first.train(4)
    good = first.snapshot()
    bad = _round_trip(tmp_path, good)
    edit(bad)
    fresh = _trainer([5, 6])
    before = fresh.parameters_digest(0)
    with pytest.raises(ConfigError, match=entry.replace("[", r"\[").replace("]", r"\]")):
        fresh.restore(bad)
    assert fresh.parameters_digest(0) == before and fresh.episodes_done == 0
    fresh.restore(good)  # still fresh: the good snapshot is taken
    assert fresh.episodes_done == 4


# -- edited results --------------------------------------------------------------------------------
def test_an_edited_or_unhashed_result_file_is_redone(tmp_path: Path, capsys) -> None:
    task = _stateful(tmp_path)
    first = run_sweep([task], tmp_path, SerialBackend(), show_progress=False).results
    path = tmp_path / "runs" / "g" / "run-0.json"
    data = read_json(path)
    check_sealed(path, data)  # written with its content hash
    assert data["digest"] == task.digest_in(tmp_path)
    edited = {**data, "result": {**data["result"], "resumed_from": 99}}
    write_json_atomic(path, edited)
    s = run_sweep([task], tmp_path, SerialBackend(), show_progress=False)
    assert s.ran == ["g/run-0"] and s.results == first
    assert f"redoing g/run-0: {path} was edited" in capsys.readouterr().err
    # edited with its content hash recomputed, but the arguments changed: their digest catches it
    data = read_json(path)
    forged = {**data, "args": {**data["args"], "units": 5}}
    write_json_atomic(path, {**forged, "content_sha256": content_sha256(forged)})
    s = run_sweep([task], tmp_path, SerialBackend(), show_progress=False)
    assert s.ran == ["g/run-0"] and "do not match its digest" in s.redone["g/run-0"]
    # a file of the previous format (no content hash) is redone, never read
    old = {k: v for k, v in read_json(path).items() if k != "content_sha256"}
    write_json_atomic(path, {**old, "format": 2, "result": {"resumed_from": 77}})
    s = run_sweep([task], tmp_path, SerialBackend(), show_progress=False)
    assert s.results == first and "without a content hash" in s.redone["g/run-0"]


@pytest.fixture(scope="module")
def set_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("sets") / "band.json"
    write_json_atomic(
        p, {"plant": "cstr", "label": "test fixture", "polytope": band_polytope().to_dict()}
    )
    return p


def _offline(set_file: Path, out: Path) -> OfflineTrainingConfig:
    data = {
        "preset": "custom-tiny",
        "runs": 2,
        "seeds_per_task": 2,
        "ppo": {"episodes": 20, "n_envs": 10, "batch_size": 500},
        "evaluation": {"n_states": 200, "batch": 200, "seed": 1},
        "set_file": str(set_file),
        "out": str(out),
        "workers": 1,
    }
    return from_dict(OfflineTrainingConfig, data)


@pytest.mark.slow
def test_a_study_with_planted_payloads_and_edited_results_completes_clean(
    set_file: Path, tmp_path: Path, capfd
) -> None:
    marker, cfg = tmp_path / "marker", _offline(set_file, tmp_path)
    runs = cfg.folder / "runs"
    (runs / ".partial").mkdir(parents=True)
    (runs / ".partial" / "runs-01-02.pkl").write_bytes(_pickle(marker))  # the probe's file
    (runs / ".partial" / "runs-01-02.state.json").write_bytes(_pickle(marker))
    (runs / "runs-01-02.json").write_bytes(_pickle(marker))
    res = read_json(offline_training.main(cfg) / "results.json")
    assert not marker.exists()
    assert len(res["failure_rate_percent"]["per_run"]) == 2
    err = capfd.readouterr().err
    assert "a pickled task state (older versions) is never loaded" in err
    assert "ignoring the saved state" in err and "redoing runs-01-02" in err
    for i in (1, 2):  # the per-run copies carry their own content hash too
        check_sealed(
            runs / "per-run" / f"run-0{i}.json", read_json(runs / "per-run" / f"run-0{i}.json")
        )

    # the probe's edit: a failure rate in a finished task file; the task is redone, the number gone
    group = read_json(runs / "runs-01-02.json")
    group["result"]["runs"][0]["checkpoints"][0]["failure_rate"] = 0.123456789
    write_json_atomic(runs / "runs-01-02.json", group)
    again = read_json(offline_training.main(cfg) / "results.json")
    assert f"redoing runs-01-02: {runs / 'runs-01-02.json'} was edited" in capfd.readouterr().err
    assert again["failure_rate_percent"] == res["failure_rate_percent"]
    assert 12.3456789 not in again["failure_rate_percent"]["per_run"]
    assert "0.123456789" not in (runs / "runs-01-02.json").read_text()
    assert "0.123456789" not in (runs / "per-run" / "run-01.json").read_text()

    # a well-formed state document naming an .npz with a pickled object inside
    task = Task("runs-01-02", "studies.offline_training:train_and_evaluate_group", {}, 1)
    digest = read_json(runs / "runs-01-02.json")["digest"]
    (runs / "runs-01-02.json").unlink()
    _state_doc(cfg.folder, task, _object_npz(marker), {"__array__": "a0"})
    doc = json.loads((runs / ".partial" / "runs-01-02.state.json").read_text())
    (runs / ".partial" / "runs-01-02.state.json").write_text(json.dumps({**doc, "digest": digest}))
    third = read_json(offline_training.main(cfg) / "results.json")
    assert not marker.exists()
    assert "cannot be read without pickle" in capfd.readouterr().err
    assert third["failure_rate_percent"] == res["failure_rate_percent"]


# -- one study per folder ------------------------------------------------------------------------
_HOLDER = """
import sys, time
from studies.lock import folder_lock
with folder_lock(sys.argv[1], command=["holder", "of", "the", "lock"]):
    print("locked", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def _hold(folder: Path, seconds: float) -> subprocess.Popen[str]:
    p = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(folder), str(seconds)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert p.stdout is not None and p.stdout.readline().strip() == "locked"
    return p


def _study_argv(out: Path, *extra: str) -> list[str]:
    missing = out / "no-such-set.json"  # past the lock the study stops at once: no training
    return ["study", "offline-training", "--out", str(out), "--set-file", str(missing), *extra]


def test_a_second_run_on_the_same_folder_stops_naming_the_holder(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "offline-training" / "quick"
    holder = _hold(folder, 30)
    try:
        assert cli.main(_study_argv(tmp_path)) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0  # one line
        assert f"{folder} is in use by pid {holder.pid} (`holder of the lock`" in err
        assert "--wait" in err
        info = lock_holder(folder / ".lock")
        assert info is not None and info["pid"] == holder.pid and "started" in info
        # another folder is not locked: that run gets past the lock (and stops at its set file)
        assert cli.main(_study_argv(tmp_path / "other")) == 2
        assert "no-such-set.json" in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait()


def test_wait_queues_behind_the_holder(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "offline-training" / "quick"
    holder = _hold(folder, 2.0)
    try:
        t0 = time.monotonic()
        assert (
            cli.main(_study_argv(tmp_path, "--wait")) == 2
        )  # the missing set file, after the lock
        waited = time.monotonic() - t0
        err = capsys.readouterr().err
        assert f"waiting for pid {holder.pid}" in err and "no-such-set.json" in err
        assert waited >= 1.0 and holder.wait(timeout=10) == 0
    finally:
        holder.kill()
        holder.wait()
    assert lock_holder(folder / ".lock") is None  # released when the command ended


def test_a_dead_holders_lock_is_taken_over(tmp_path: Path, capsys) -> None:
    holder = _hold(tmp_path, 60)
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    assert lock_holder(tmp_path / ".lock")["pid"] == holder.pid  # left behind by the killed one
    with folder_lock(tmp_path) as path:
        assert lock_holder(path)["pid"] == os.getpid()
        with folder_lock(tmp_path):  # reentrant within a process
            pass
        assert lock_holder(path)["pid"] == os.getpid()
    err = capsys.readouterr().err
    assert f"taking over the lock of {tmp_path.resolve()} from pid {holder.pid}" in err
    assert "no longer running" in err and err.count("taking over") == 1


def test_the_lock_is_exclusive_between_processes_and_released(tmp_path: Path) -> None:
    with folder_lock(tmp_path):
        code = subprocess.run(
            [sys.executable, "-c", _HOLDER, str(tmp_path), "0"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert code.returncode == 1 and "FolderLockedError" in code.stderr
        assert f"in use by pid {os.getpid()}" in code.stderr
    done = subprocess.run(
        [sys.executable, "-c", _HOLDER, str(tmp_path), "0"], cwd=ROOT, capture_output=True,
        text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0 and done.stdout.strip() == "locked"
    holder = _hold(tmp_path, 30)
    try:
        with pytest.raises(FolderLockedError), folder_lock(tmp_path):  # the CLI's exit status 2
            pass
    finally:
        holder.kill()
        holder.wait()


def test_every_study_command_takes_its_folders_lock_and_has_wait(tmp_path: Path) -> None:
    parser = cli.build_parser(lazy=False)
    for name, entry in study_entries().items():
        args = parser.parse_args(["study", name, "--out", str(tmp_path), "--wait"])
        assert args.wait is True
        folder = Path(args.folder_of(args))
        assert folder == tmp_path / name / "quick", name
        study = entry.load()
        assert folder == Path(study.config_from_args(args).folder)  # the config's own view
    args = parser.parse_args(["report"])
    assert getattr(args, "folder_of", None) is None  # not a study: no lock
