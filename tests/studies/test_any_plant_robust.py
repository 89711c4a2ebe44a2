"""The robust, timing and objectives studies on a second plant (the isothermal Van de Vusse
reactor), end to end at tiny sizes from main() and from the command line: each records the plant
it ran on, takes that plant's checks, models and economics, and refuses the CSTR's set."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controllers.plant_models import backup_lqr, controller_model
from controllers.ppo import CISPPO
from controllers.ppo_config import PPOConfig
from controllers.safety import make_check, resolve_linearizer
from plantsim.config import ConfigError, from_dict, to_dict
from plantsim.envs import CISVecEnv
from plantsim.invariance import CISConfig, FitConfig
from plantsim.io import read_json
from plantsim.plant_config import PlantConfig, resolve_plant
from plantsim.plants import VAN_DE_VUSSE, register_plant, unregister_plant
from studies import objectives, online_robust, timing
from studies.cli import build_parser
from studies.cli import main as cli_main
from tests.standins import tiny_sets

VDV = PlantConfig(name="van_de_vusse")
TINY_EVAL = {"n_states": 20, "batch": 20, "seed": 1, "episode_steps": 30}


def _sets(plant: PlantConfig, out: Path, fit: FitConfig) -> Path:
    return tiny_sets(plant, out, fit, robust=True)


@pytest.fixture(scope="module")
def vdv(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("vdv-robust")
    sets = _sets(VDV, root / "sets", FitConfig(n_directions=4))  # axis-aligned: see van_de_vusse
    rp = resolve_plant(VDV)
    rcis = rp.load_set(sets / "rcis.json", robust=True)
    agent = CISPPO(
        CISVecEnv(rp.batch(10), rcis.polytope), rp.spec, PPOConfig(episodes=20, n_envs=10, seed=4)
    )
    agent.train(20)
    agent.save(root / "agent")
    return {"root": root, "sets": sets, "rcis": rcis, "agent": root / "agent"}


@pytest.fixture(scope="module")
def cstr_sets(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper CSTR's CIS and RCIS (the test-suite grid of tests/studies/test_online_robust.py;
    24 x 24 certifies no RCIS polytope for the CSTR)."""
    from plantsim.invariance import CSTREnclosureModel, compute_invariant_set

    root = tmp_path_factory.mktemp("cstr-robust")
    cfg = CISConfig(n_cells=(64, 64), n_inputs=(31,), substeps=4, outer=False)
    fit = FitConfig(n_directions=16, regrow_steps=1)
    cis = compute_invariant_set(CSTREnclosureModel(), cfg, fit)
    cis.save(root / "cis.json")
    rcis = compute_invariant_set(CSTREnclosureModel(), cfg, fit, robust=True,
                                 contained_in=cis.polytope)  # fmt: skip
    rcis.save(root / "rcis.json")
    return root


def _robust_cfg(vdv: dict, out: Path, **kw) -> online_robust.OnlineRobustConfig:
    data = {
        "preset": "custom-tiny",
        "episodes": 3,
        "milp_episodes": 1,
        "episode_steps": 30,
        "env": {"episode_steps": 30},
        "evaluation": TINY_EVAL,
        "chunk": 2,
        "supervisor": {"max_itr": 2, "anchor_size": 16},
        "agent": str(vdv["agent"]),
        "without_agent": str(vdv["agent"]),
        "set_file": str(vdv["sets"] / "rcis.json"),
        "cis_file": str(vdv["sets"] / "cis.json"),
        "out": str(out),
        "plant": to_dict(VDV),
        **kw,
    }
    return from_dict(online_robust.OnlineRobustConfig, data)


def test_online_robust_runs_on_van_de_vusse_with_its_own_checks(vdv: dict, tmp_path: Path) -> None:
    folder = online_robust.main(_robust_cfg(vdv, tmp_path))
    res = read_json(folder / "results.json")
    assert (
        res["plant"]["name"] == "van_de_vusse" and res["config"]["plant"]["name"] == "van_de_vusse"
    )
    arms = res["arms"]
    assert set(arms) == {
        "sound-uniform", "sound-adversarial", "sound-worst", "closed-form-uniform",
        "closed-form-adversarial", "closed-form-worst", "milp-uniform", "milp-worst",
        "nominal-uniform", "nominal-adversarial", "nominal-worst",
    }  # fmt: skip
    for name in ("sound-uniform", "sound-adversarial", "sound-worst"):
        assert arms[name]["episodes_left_R_r"] == 0, name  # the sound worst case keeps it in R_r
        assert arms[name]["steps_outside_R_r"] == 0, name
    # the generic paths: generated-C sound check on the derived bounds, FMU central differences
    checks = res["checks"]
    assert checks["sound"]["backend"] == "generated"
    assert checks["sound"]["model"]["model"] == "van_de_vusse"
    assert checks["sound"]["model"]["second_derivative_bounds"] == "interval"
    assert checks["closed-form"]["linearizer"]["kind"] == "fmu_central_differences"
    assert "van_de_vusse" in checks["closed-form"]["linearizer"]["fmu"]
    # no paper numbers beside another plant's
    assert res["offline_failure_table"]["rcis_agent"]["paper_percent"] is None
    assert (folder / "arms" / "sound-uniform" / "chunk-0000.json").exists()


def test_online_robust_refuses_the_cstrs_set_and_the_cstrs_fast_path(
    vdv: dict, cstr_sets: Path, tmp_path: Path
) -> None:
    with pytest.raises(ConfigError, match="cannot be used as the RCIS of 'van_de_vusse'"):
        online_robust.main(_robust_cfg(vdv, tmp_path, set_file=str(cstr_sets / "rcis.json")))
    assert not (tmp_path / "online-robust").exists()  # nothing ran
    with pytest.raises(ConfigError, match="hybrid linearizer is the paper CSTR's"):
        make_check(
            "closed-form", vdv["rcis"].polytope, linearizer="hybrid", plant=resolve_plant(VDV)
        )
    # the CSTR's own set is refused for the CSTR with other parameters too (named)
    ua = PlantConfig(parameters={"UA": 40_000.0})
    with pytest.raises(ConfigError, match=r"UA: 50000.0 in the set file, 40000.0"):
        online_robust.main(
            _robust_cfg(vdv, tmp_path, plant=to_dict(ua), set_file=str(cstr_sets / "rcis.json"))
        )


def test_cstr_checks_keep_their_fast_paths_with_the_plants_parameters(cstr_sets: Path) -> None:
    from controllers.safety import CSTRSensitivityModel, HybridLinearizer, ModelLinearizer

    rp = resolve_plant(PlantConfig(parameters={"UA": 40_000.0}))
    R = resolve_plant().load_set(cstr_sets / "rcis.json", robust=True).polytope
    sound = make_check("sound", R, plant=rp)
    assert sound.backend == "c" and isinstance(sound.model, CSTRSensitivityModel)
    assert sound.model.params.UA == 40_000.0
    hybrid = make_check("closed-form", R, linearizer="hybrid", plant=rp)
    assert isinstance(hybrid.linearizer, HybridLinearizer)
    assert hybrid.linearizer.params.UA == 40_000.0
    own = make_check("closed-form", R, plant=rp)  # auto: the C model, the UA
    assert isinstance(own.linearizer, ModelLinearizer) and own._own
    assert own.linearizer.params.UA == 40_000.0
    # a user's CSTR FMU: auto takes that FMU's step as the nominal prediction
    foreign = resolve_plant(PlantConfig(fmu=str(rp.fmu_path)))
    assert resolve_linearizer("auto", foreign) == "hybrid"
    assert resolve_linearizer("auto", resolve_plant(VDV)) == "fmu"
    with pytest.raises(ConfigError, match="model linearizer is the paper CSTR's"):
        resolve_linearizer("model", resolve_plant(VDV))
    # the controllers' model is the hand-written CSTR model with the plant's UA
    x, u = np.array([0.5, 350.0]), np.array([300.0])
    np.testing.assert_allclose(
        controller_model(rp).rhs(x, u), rp.definition.numpy_rhs(x, u), rtol=1e-12
    )
    assert backup_lqr(rp).spec.name == "cstr"


def test_timing_runs_on_van_de_vusse(vdv: dict, cstr_sets: Path, tmp_path: Path) -> None:
    data = {"preset": "custom-tiny", "samples": 4, "updates": 2,
            "set_file": str(vdv["sets"] / "rcis.json"), "out": str(tmp_path),
            "plant": to_dict(VDV)}  # fmt: skip
    folder = timing.main(from_dict(timing.TimingConfig, data))
    res = read_json(folder / "results.json")
    assert res["plant"]["name"] == "van_de_vusse"
    assert set(res["checks"]) == {
        "nominal", "closed-form", "closed-form-casadi", "milp", "milp-cold", "milp-rebuilt",
        "sound",
    }  # fmt: skip
    assert res["checks"]["milp"]["decisions_differ"] == 0
    assert res["checks"]["milp"]["max_abs_margin_diff_vs_closed_form"] < 1e-9
    assert "closed_form_over_casadi" in res["ratios"]
    assert res["check_descriptions"]["sound"]["backend"] == "generated"
    with pytest.raises(ConfigError, match="cannot be used as the RCIS of 'van_de_vusse'"):
        timing.main(
            from_dict(
                timing.TimingConfig,
                {
                    **data,
                    "set_file": str(cstr_sets / "rcis.json"),
                    "out": str(tmp_path / "refused"),
                },
            )  # fmt: skip
        )
    assert not (tmp_path / "refused").exists()


def _objectives_cfg(vdv: dict, out: Path, **kw) -> objectives.ObjectivesConfig:
    data = {
        "preset": "custom-tiny",
        "ppo": {"episodes": 20, "n_envs": 10, "episode_steps": 30, "batch_size": 300},
        "episodes": 2,
        "episode_steps": 30,
        "chunk": 2,
        "supervisor": {"max_itr": 2, "anchor_size": 16},
        "mpc_horizon": 5,
        "set_file": str(vdv["sets"] / "rcis.json"),
        "out": str(out),
        "workers": 1,
        "plant": to_dict(VDV),
        **kw,
    }
    return from_dict(objectives.ObjectivesConfig, data)


def test_objectives_run_on_van_de_vusse_with_its_economics(vdv: dict, tmp_path: Path) -> None:
    folder = objectives.main(_objectives_cfg(vdv, tmp_path))
    res = read_json(folder / "results.json")
    assert res["plant"]["name"] == "van_de_vusse"
    assert "D c_B" in res["economic_cost"]["doc"]
    assert res["zone"]["low"] == [None, 1.24]
    ctl = res["controllers"]
    assert set(ctl) == {"regular", "economic", "economic-zone", "mpc", "mpc+supervisor"}
    for k in ("regular", "economic", "economic-zone", "mpc+supervisor"):
        assert ctl[k]["episodes_left_R_r"] == 0, k
        assert ctl[k]["paper_L_e_mean"] is None
    # L_e is the plant's: 1000 D c_B summed over the episode (Fig. 9's episode, from its CSV)
    rows = np.genfromtxt(folder / "trajectories_fig9.csv", delimiter=",", names=True,
                         dtype=None, encoding="utf-8")  # fmt: skip
    assert rows.dtype.names == ("controller", "k", "cA", "cB", "D")
    for name, v in res["fig9"].items():
        r = rows[rows["controller"] == name]
        le = np.sum(1000.0 * r["D"][:-1] * r["cB"][1:])
        assert v["L_e"] == pytest.approx(le, rel=1e-12)
    # the economic optimum over R_r: a steady state on the set's lower c_B facet
    opt = res["economic_optimum_over_R_r"]
    rp = resolve_plant(VDV)
    assert np.allclose(rp.definition.numpy_rhs(opt["x"], opt["u"]), 0.0, atol=1e-9)
    assert vdv["rcis"].polytope.contains(np.array(opt["x"]), tol=1e-8)
    header = (folder / "episodes.csv").read_text().splitlines()[0]
    assert header.endswith("cA_settled,cB_settled")


def test_objectives_refuse_a_plant_without_economics_before_training(
    vdv: dict, cstr_sets: Path, tmp_path: Path
) -> None:
    fmu = str(resolve_plant(VDV).fmu_path)
    bare = replace(VAN_DE_VUSSE, name="vdv_no_economics", economic=None)
    register_plant(bare)
    try:
        cfg = _objectives_cfg(vdv, tmp_path, plant={"name": "vdv_no_economics", "fmu": fmu})
        with pytest.raises(ConfigError, match="plant 'vdv_no_economics' has none"):
            objectives.main(cfg)
    finally:
        unregister_plant("vdv_no_economics")
    # and the CSTR's RCIS for Van de Vusse
    with pytest.raises(ConfigError, match="cannot be used as the RCIS of 'van_de_vusse'"):
        objectives.main(_objectives_cfg(vdv, tmp_path, set_file=str(cstr_sets / "rcis.json")))
    assert not (tmp_path / "objectives").exists()  # nothing was trained


def test_the_three_commands_take_the_plant_options(
    vdv: dict, cstr_sets: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    parser = build_parser(lazy=False)
    # --plant moves every default under results/plants/<label>/ (sets, agents, results)
    args = parser.parse_args(["study", "online-robust", "--plant", "van_de_vusse"])
    cfg = online_robust.OnlineRobust.config_from_args(args)
    root = Path("results/plants/van_de_vusse")
    assert cfg.plant == VDV and Path(cfg.out) == root
    assert Path(cfg.set_file) == root / "sets" / "rcis.json"
    assert Path(cfg.cis_file) == root / "sets" / "cis.json"
    assert (
        cfg.agent_folder == root / "robust" / "offline-training" / "quick" / "runs" / "run-01-agent"
    )
    args = parser.parse_args(["study", "timing", "--param", "UA=40000"])
    cfg_t = timing.Timing.config_from_args(args)
    assert cfg_t.plant.parameters == {"UA": 40_000.0}
    assert Path(cfg_t.set_file) == Path("results/plants/cstr-UA40000/sets/rcis.json")
    args = parser.parse_args(["study", "objectives", "--plant", "van_de_vusse", "--no-mpc"])
    cfg_o = objectives.Objectives.config_from_args(args)
    assert cfg_o.plant == VDV and Path(cfg_o.out) == root and not cfg_o.mpc
    # run from the command line: a tiny config file, the plant by option
    tiny = tmp_path / "tiny.json"
    tiny.write_text(
        json.dumps({**to_dict(_robust_cfg(vdv, tmp_path)), "plant": to_dict(PlantConfig())})
    )
    out = tmp_path / "cli"
    rc = cli_main(["study", "online-robust", "--config", str(tiny), "--plant", "van_de_vusse",
                   "--out", str(out), "--set-file", str(vdv["sets"] / "rcis.json"),
                   "--cis-file", str(vdv["sets"] / "cis.json"),
                   "--checks", "nominal,closed-form"])  # fmt: skip
    assert rc == 0
    res = read_json(out / "online-robust" / "custom-tiny" / "results.json")
    assert res["plant"]["name"] == "van_de_vusse"
    assert set(res["checks"]) == {"nominal", "closed-form"}
    refused = tmp_path / "t"
    rc = cli_main(["study", "timing", "--plant", "van_de_vusse", "--preset", "quick",
                   "--set-file", str(cstr_sets / "rcis.json"), "--out", str(refused)])  # fmt: skip
    assert rc == 2 and "cannot be used as the RCIS of 'van_de_vusse'" in capsys.readouterr().err
