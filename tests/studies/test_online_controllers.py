"""Any controller under the Safety Supervisor, from the command line (online-stability and
online-robust with ``--controller``; tiny sizes, real FMU, a coarse certified CIS)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controllers.proposers import check_controller, controller_label, learns
from plantsim.config import ConfigError
from plantsim.invariance import CISConfig, CSTREnclosureModel, compute_invariant_set
from plantsim.io import read_json
from studies import cli

USER_CONTROLLER = '''
import numpy as np


class Constant:
    """A user's controller: the middle of U, whatever the state."""

    def __init__(self, plant):
        self.u = 0.5 * (plant.spec.U.lo + plant.spec.U.hi)
        self.resets = 0

    def act(self, x):
        return self.u.copy()

    def reset(self):
        self.resets += 1


def make(plant):
    return Constant(plant)
'''


@pytest.fixture(scope="module")
def set_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("controllers")
    cis = compute_invariant_set(CSTREnclosureModel(), CISConfig(n_cells=(32, 32), n_inputs=(13,)))
    return cis.save(root / "cis.json")


def _stability(set_file: Path, out: Path, *extra: str) -> int:
    return cli.main(
        ["study", "online-stability", "--preset", "quick", "--episodes", "2",
         "--episode-steps", "20", "--env.episode-steps", "20", "--evaluation.n-states", "10",
         "--evaluation.batch", "10", "--evaluation.episode-steps", "20", "--chunk", "1",
         "--set-file", str(set_file), "--out", str(out), *extra]
    )  # fmt: skip


@pytest.mark.parametrize("name", ["lqr", "mpc"])
def test_a_named_controller_runs_under_the_supervisor(
    name: str, set_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _stability(set_file, tmp_path, "--controller", name) == 0
    printed = capsys.readouterr().out
    assert f"controller {name}" in printed and "does not learn" in printed
    folder = tmp_path / "online-stability" / "quick" / name
    res = read_json(folder / "results.json")
    assert res["controller"] == name and res["learns"] is False
    assert res["config"]["controller"] == name and res["agent"] is None
    on = res["online"]
    assert on["episodes"] == 2 and on["episodes_left_R"] == 0
    assert on["updates"] == 0 and on["resolved_by_retraining"] == 0  # retraining off
    assert res["failure_rate_percent"]["retrained"] is None
    assert not (folder / "retrained-agent").exists()
    assert not (tmp_path / "online-stability" / "quick" / "results.json").exists()
    # the run resumes (its chunks are the controller's own) to the same rows
    rows = (folder / "episodes.csv").read_text()
    (folder / "state" / "chunk-0001.json").unlink()
    assert _stability(set_file, tmp_path, "--controller", name) == 0
    assert "resuming online-stability after 1 episodes" in capsys.readouterr().err
    assert _same_rows(rows, (folder / "episodes.csv").read_text())


def _same_rows(a: str, b: str) -> bool:
    """Equal up to the time column (the last)."""
    ra = [line.split(",")[:-1] for line in a.strip().splitlines()]
    rb = [line.split(",")[:-1] for line in b.strip().splitlines()]
    return ra == rb


def test_a_user_controller_from_a_file_runs_and_records_learns_false(
    set_file: Path, tmp_path: Path
) -> None:
    src = tmp_path / "my_ctrl.py"
    src.write_text(USER_CONTROLLER, encoding="utf-8")
    assert _stability(set_file, tmp_path, "--controller", f"{src}:make") == 0
    folder = tmp_path / "online-stability" / "quick" / "my_ctrl.make"
    res = read_json(folder / "results.json")
    assert res["controller"] == f"{src}:make" and res["learns"] is False
    assert res["online"]["episodes_left_R"] == 0 and res["online"]["updates"] == 0
    assert res["agent_digest_offline"] is None
    rows = np.loadtxt(folder / "episodes.csv", delimiter=",", skiprows=1, ndmin=2)
    assert rows.shape[0] == 2


def test_bad_controller_names_are_one_line_listing_the_choices(
    set_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _stability(set_file, tmp_path, "--controller", "pid") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller = 'pid' is not valid" in err[0]
    assert "agent, mpc, lqr, or module:attr" in err[0]
    assert _stability(set_file, tmp_path, "--controller", "no_such_module_xyz:make") == 2
    assert "cannot import 'no_such_module_xyz'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="choose one of: agent, mpc, lqr"):
        check_controller("", "X.controller")
    assert controller_label("pkg.mod:Factory") == "pkg.mod.Factory"


def test_what_learns() -> None:
    class Fixed:
        def act(self, x):  # noqa: ANN001, ANN202
            return x

    class Agent(Fixed):
        def sample(self, x, n, rng):  # noqa: ANN001, ANN202
            return x

        def online_update(self, *a, **k):  # noqa: ANN002, ANN003, ANN202
            return {}

    assert not learns(Fixed()) and learns(Agent())


def test_online_robust_takes_a_controller_too(tmp_path: Path) -> None:
    from plantsim.invariance import FitConfig

    cfg_sets = CISConfig(n_cells=(64, 64), n_inputs=(31,), substeps=4, outer=False)
    fit = FitConfig(n_directions=16, regrow_steps=1)
    model = CSTREnclosureModel()
    cis = compute_invariant_set(model, cfg_sets, fit)
    rcis = compute_invariant_set(model, cfg_sets, fit, robust=True, contained_in=cis.polytope)
    rcis_file = rcis.save(tmp_path / "rcis.json")
    code = cli.main(
        ["study", "online-robust", "--preset", "quick", "--controller", "lqr", "--episodes", "2",
         "--episode-steps", "20", "--env.episode-steps", "20", "--evaluation.n-states", "10",
         "--evaluation.batch", "10", "--evaluation.episode-steps", "20", "--chunk", "1",
         "--checks", "closed-form,nominal", "--disturbances", "uniform",
         "--set-file", str(rcis_file), "--cis-file", "", "--out", str(tmp_path)]
    )  # fmt: skip
    assert code == 0
    res = read_json(tmp_path / "online-robust" / "quick" / "lqr" / "results.json")
    assert res["controller"] == "lqr" and res["learns"] is False
    assert set(res["arms"]) == {"closed-form-uniform", "nominal-uniform"}
    assert all(a["updates"] == 0 for a in res["arms"].values())
    assert res["offline_failure_table"]["without_rcis_agent"] is None
