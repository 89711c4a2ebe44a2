"""End-to-end test of the objectives study (tiny sizes, real FMU, a real certified RCIS)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plantsim.config import ConfigError, from_dict
from plantsim.invariance import CISConfig, CSTREnclosureModel, FitConfig, compute_invariant_set
from plantsim.io import read_json
from studies import objectives
from studies.common import load_preset
from studies.objectives import ObjectivesConfig


@pytest.fixture(scope="module")
def set_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg_sets = CISConfig(n_cells=(64, 64), n_inputs=(31,), substeps=4, outer=False)
    fit = FitConfig(n_directions=16, regrow_steps=1)
    model = CSTREnclosureModel()
    cis = compute_invariant_set(model, cfg_sets, fit)
    rcis = compute_invariant_set(model, cfg_sets, fit, robust=True, contained_in=cis.polytope)
    return rcis.save(tmp_path_factory.mktemp("obj") / "rcis.json")


def _cfg(set_file: Path, out: Path, **kw) -> ObjectivesConfig:
    data = {
        "preset": "custom-tiny",
        "ppo": {"episodes": 20, "n_envs": 10, "episode_steps": 30, "batch_size": 300},
        "episodes": 3,
        "episode_steps": 30,
        "chunk": 2,
        "supervisor": {"max_itr": 2, "anchor_size": 16},
        "set_file": str(set_file),
        "out": str(out),
        "workers": 2,
        **kw,
    }
    return from_dict(ObjectivesConfig, data)


def test_objectives_study_end_to_end(set_file: Path, tmp_path: Path) -> None:
    cfg = _cfg(set_file, tmp_path)
    folder = objectives.main(cfg)
    res = read_json(folder / "results.json")
    ctl = res["controllers"]
    assert set(ctl) == {"regular", "economic", "economic-zone", "mpc", "mpc+supervisor"}
    for k in ("regular", "economic", "economic-zone", "mpc+supervisor"):
        assert ctl[k]["episodes_left_R_r"] == 0, k  # under the robust supervisor
        assert ctl[k]["episodes"] == 3
    # L_e is the paper's sum over the episode, recomputed here from the episode rows
    rows = np.genfromtxt(
        folder / "episodes.csv", delimiter=",", names=True, dtype=None, encoding="utf-8"
    )
    le = {k: [r["L_e"] for r in rows if str(r["controller"]) == k] for k in ctl}
    assert np.isclose(np.mean(le["economic"]), ctl["economic"]["L_e_mean"])
    assert 0 <= ctl["economic"]["episodes_beating_regular"] <= 3
    # the economic-zone objective's r2 is lowered only as far as min r1 > r2 needs
    r2 = ctl["economic-zone"]["r2"]
    assert r2["min_r1"] - r2["r2"] >= 500 and ctl["regular"]["r2"]["r2"] == -1000
    assert ctl["mpc"]["seconds_per_step"]["median"] > 0
    for k, c in ctl.items():  # every controller's input movement, on its own episodes
        assert c["movement"]["episodes"] == 3, k
        assert all(0.0 <= v <= 1.0 for v in c["movement"]["share_of_steps_at_U_bound"].values())
    for name in ("fig9_states.png", "inputs.png", "le_per_episode.png", "trajectories_fig9.csv"):
        assert (folder / name).exists()
    assert set(res["fig9"]) == {"economic agent", "economic-zone agent"}


def test_objectives_config_errors_and_presets(set_file: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="distinct"):
        _cfg(set_file, tmp_path, agents=[{"name": "economic"}, {"name": "economic"}])
    with pytest.raises(ConfigError):
        _cfg(set_file, tmp_path, agents=[{"name": "profit"}])
    for preset in ("quick", "default", "paper"):
        assert load_preset(ObjectivesConfig, "objectives", preset).preset == preset
    assert load_preset(ObjectivesConfig, "objectives", "paper").episodes == 500
