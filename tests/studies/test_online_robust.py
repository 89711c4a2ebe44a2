"""End-to-end test of the online-robust study (tiny sizes, real FMU, a real certified RCIS)."""

from __future__ import annotations

from pathlib import Path
from unittest.mock import ANY

import numpy as np
import pytest

from controllers.closed_loop import run_closed_loop
from controllers.ppo import CISPPO
from controllers.ppo_config import PPOConfig
from controllers.safety import ModelLinearizer, make_check
from plantsim.config import ConfigError, from_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.disturbance import AdversarialDisturbance, WorstCaseDisturbance
from plantsim.envs import CISVecEnv
from plantsim.fmu_plant import cstr_batch, cstr_plant
from plantsim.invariance import CISConfig, CSTREnclosureModel, FitConfig, compute_invariant_set
from plantsim.io import read_json
from plantsim.plant_config import resolve_plant
from studies import online_robust
from studies.common import load_preset
from studies.online_robust import OnlineRobustConfig


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("robust")
    # the test-suite resolution of tests/plantsim/test_invariance.py (a few seconds)
    cfg_sets = CISConfig(n_cells=(64, 64), n_inputs=(31,), substeps=4, outer=False)
    fit = FitConfig(n_directions=16, regrow_steps=1)
    model = CSTREnclosureModel()
    cis = compute_invariant_set(model, cfg_sets, fit)
    rcis = compute_invariant_set(model, cfg_sets, fit, robust=True, contained_in=cis.polytope)
    set_file = rcis.save(root / "rcis.json")
    cis_file = cis.save(root / "cis.json")
    cfg = PPOConfig(episodes=30, n_envs=10, seed=4)
    agent = CISPPO(CISVecEnv(cstr_batch(10), rcis.polytope), CSTR_SPEC, cfg)
    agent.train(30)
    agent.save(root / "agent")
    return {"rcis": rcis, "set_file": set_file, "cis_file": cis_file, "agent": root / "agent"}


def _cfg(setup: dict, out: Path, **kw) -> OnlineRobustConfig:
    data = {
        "preset": "custom-tiny",
        "episodes": 4,
        "milp_episodes": 1,
        "episode_steps": 30,
        "env": {"episode_steps": 30},
        "evaluation": {"n_states": 40, "batch": 40, "seed": 1, "episode_steps": 30},
        "chunk": 2,
        "supervisor": {"max_itr": 2, "anchor_size": 16},
        "agent": str(setup["agent"]),
        "without_agent": str(setup["agent"]),  # the table's second agent: no training here
        "set_file": str(setup["set_file"]),
        "cis_file": str(setup["cis_file"]),
        "out": str(out),
        **kw,
    }
    return from_dict(OnlineRobustConfig, data)


def test_worst_case_arms_stay_in_the_rcis(setup: dict, tmp_path: Path) -> None:
    folder = online_robust.main(_cfg(setup, tmp_path))
    res = read_json(folder / "results.json")
    arms = res["arms"]
    assert set(arms) == {
        "sound-uniform", "sound-adversarial", "sound-worst", "closed-form-uniform",
        "closed-form-adversarial", "closed-form-worst", "milp-uniform", "milp-worst",
        "nominal-uniform", "nominal-adversarial", "nominal-worst",
    }  # fmt: skip
    # the sound check holds against the plant's own worst w too
    for name in ("sound-uniform", "sound-adversarial", "sound-worst"):
        assert arms[name]["episodes_left_R_r"] == 0 and arms[name]["steps_outside_R_r"] == 0
    assert set(res["disturbances"]) == {"uniform", "adversarial", "worst"}
    assert "linearization" in res["disturbances"]["adversarial"]
    assert res["worst_case_search"]["evaluations_per_step"] == 25 + 2 * 2 * 4 * 2
    for name, a in arms.items():  # the search's cost is recorded where it ran
        assert (a["disturbance_seconds_per_step"] is not None) == name.endswith("-worst")
    assert arms["milp-worst"]["episodes"] == 1
    for name, a in arms.items():  # each arm's input movement, over its own episodes
        assert a["movement"]["episodes"] == a["episodes"], name
    for name in ("arms.csv", "exits.png", "config.json", "state_trajectories.png"):
        assert (folder / name).exists()
    # every arm ran its episodes; the MILP's arm fewer (its cost is HiGHS's)
    assert arms["sound-adversarial"]["episodes"] == 4 and arms["milp-uniform"]["episodes"] == 1
    table = res["offline_failure_table"]
    rcis_row, without_row = table["rcis_agent"], table["without_rcis_agent"]
    assert rcis_row["paper_percent"] == 6.41 and without_row["paper_percent"] == 34.30
    assert rcis_row["failure_percent"] == res["offline_failure_percent"]
    # the same agent given twice: the same test, the same number
    assert without_row["failure_percent"] == rcis_row["failure_percent"]
    assert "leaves R_r" in table["test"]
    assert 0.0 <= without_row["failure_percent_on_cis_test"] <= 100.0
    assert "34.30" in without_row["cis_test"]


def test_an_interrupted_arm_resumes_where_it_stopped(
    setup: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """Three chunks per arm; the run dies in the third. Only the latest agent is kept on disk,
    so the resume must start after chunk 2 (not from scratch) and end with the same numbers."""
    from controllers import online

    kw = {"episodes": 6, "checks": ["closed-form"], "disturbances": ["uniform"]}
    clean = read_json(online_robust.main(_cfg(setup, tmp_path / "a", **kw)) / "results.json")
    real = online.run_closed_loop
    calls = {"n": 0}

    def dying(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 6:  # the second episode of the third chunk
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(online, "run_closed_loop", dying)
    with pytest.raises(KeyboardInterrupt):
        online_robust.main(_cfg(setup, tmp_path / "b", **kw))
    calls["n"] = 0
    monkeypatch.setattr(online, "run_closed_loop", lambda *a, **k: (
        calls.__setitem__("n", calls["n"] + 1), real(*a, **k))[1])  # fmt: skip
    capsys.readouterr()
    folder = online_robust.main(_cfg(setup, tmp_path / "b", **kw))
    assert "resuming closed-form-uniform after 4 episodes" in capsys.readouterr().err
    assert calls["n"] == 2  # only the third chunk ran again
    resumed = read_json(folder / "results.json")
    a, b = clean["arms"]["closed-form-uniform"], resumed["arms"]["closed-form-uniform"]
    for key in ("episodes_left_R_r", "steps_outside_R_r", "unsafe_proposals", "updates"):
        assert a[key] == b[key]
    # which arms run is not part of an arm's identity: adding one keeps the finished arm
    calls["n"] = 0
    online_robust.main(_cfg(setup, tmp_path / "b", **{**kw, "checks": ["nominal", "closed-form"]}))
    assert calls["n"] == 6  # the nominal arm's episodes only


def test_worst_arms_run_beside_the_arms_already_run(
    setup: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """Adding the worst-case disturbance (or changing its search) reruns only its arms."""
    from controllers import online

    real = online.run_closed_loop
    calls = {"all": 0, "worst": 0}

    def counting(*args, **kwargs):
        calls["all"] += 1
        calls["worst"] += isinstance(kwargs.get("disturbance"), WorstCaseDisturbance)
        return real(*args, **kwargs)

    monkeypatch.setattr(online, "run_closed_loop", counting)
    kw = {"checks": ["closed-form"], "disturbances": ["uniform"]}
    first = read_json(online_robust.main(_cfg(setup, tmp_path, **kw)) / "results.json")
    assert calls == {"all": 4, "worst": 0} and first["worst_case_search"] is None
    for worst, runs in (
        ({}, 4),
        ({"grid": 3, "rounds": 1}, 4),
        ({"grid": 3, "rounds": 1}, 0),
    ):
        calls.update(all=0, worst=0)
        capsys.readouterr()
        cfg = _cfg(setup, tmp_path, **{**kw, "disturbances": ["uniform", "worst"]}, worst=worst)
        res = read_json(online_robust.main(cfg) / "results.json")
        assert calls == {"all": runs, "worst": runs}  # the uniform arm was kept every time
        assert res["arms"]["closed-form-uniform"] == {**first["arms"]["closed-form-uniform"],
                                                      "wall_seconds": ANY}  # fmt: skip
        a = res["arms"]["closed-form-worst"]
        assert a["disturbance"] == "worst" and a["episodes"] == 4
        assert (a["disturbance_seconds_per_step"] is None) == (runs == 0)
        out = capsys.readouterr().out
        assert "closed-form  worst" in out and "worst: each step the w in W" in out
    assert res["worst_case_search"]["evaluations_per_step"] == 9 + 1 * 2 * 4 * 2


def test_adversarial_disturbance_uses_the_checks_worst_w(setup: dict) -> None:
    Rr = setup["rcis"].polytope
    check = make_check("closed-form", Rr, plant=resolve_plant())
    adv = AdversarialDisturbance(check, CSTR_SPEC.W)
    x0 = Rr.sample(np.random.default_rng(0), 1)[0]
    u = np.array([300.0])
    w = adv(0, x0, np.random.default_rng(0), u)
    assert np.array_equal(w, check.check(x0, u).w_worst[0])
    assert np.all(np.abs(w) <= CSTR_SPEC.W.hi + 1e-12)

    class Const:
        def act(self, x):
            return u

    traj = run_closed_loop(cstr_plant(), Const(), x0, 5, disturbance=adv)
    assert np.array_equal(traj.w[0], w) and np.all(np.abs(traj.w) > 0)


def test_bad_settings_and_missing_inputs(setup: dict, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="checks"):
        _cfg(setup, tmp_path, checks=["gurobi"])
    with pytest.raises(ConfigError, match="offline-training"):
        online_robust.main(_cfg(setup, tmp_path, agent=str(tmp_path / "none")))
    with pytest.raises(ConfigError, match="--robust"):
        online_robust.main(_cfg(setup, tmp_path, set_file=str(tmp_path / "x.json")))
    for preset in ("quick", "default", "paper"):
        assert load_preset(OnlineRobustConfig, "online_robust", preset).preset == preset
    with pytest.raises(ConfigError, match=r"linearizer = 'finite' is not valid; choose one of"):
        _cfg(setup, tmp_path, linearizer="finite")


def test_the_linearizer_is_part_of_the_arms_that_use_it(setup: dict, tmp_path: Path) -> None:
    from studies.online_robust import _arm_key

    cfg = _cfg(setup, tmp_path)
    assert "linearizer" not in _arm_key(cfg, "sound", "uniform", "model")
    assert "linearizer" not in _arm_key(cfg, "nominal", "worst", "model")
    for c, d in (("closed-form", "uniform"), ("milp", "worst"), ("sound", "adversarial")):
        assert _arm_key(cfg, c, d, "model")["linearizer"] == "model"
        assert _arm_key(cfg, c, d, "model") != _arm_key(cfg, c, d, "fmu")
    check = make_check("closed-form", setup["rcis"].polytope, plant=resolve_plant())
    assert isinstance(check.linearizer, ModelLinearizer)


def test_timing_study_reports_every_check(setup: dict, tmp_path: Path) -> None:
    from studies import timing

    cfg = from_dict(
        timing.TimingConfig,
        {"preset": "custom-tiny", "samples": 8, "updates": 2, "set_file": str(setup["set_file"]),
         "out": str(tmp_path)},
    )  # fmt: skip
    res = read_json(timing.main(cfg) / "results.json")
    assert set(res["checks"]) == {
        "nominal", "closed-form", "closed-form-hybrid", "closed-form-fmu", "milp", "milp-cold",
        "milp-rebuilt", "sound",
    }  # fmt: skip
    for v in res["checks"].values():
        assert 0 < v["check"]["median"] <= v["check"]["p95"] <= v["check"]["max"]
        assert v["check"]["n"] == 8 and v["update"]["n"] == 2
    assert res["checks"]["milp"]["max_abs_margin_diff_vs_closed_form"] < 1e-6
    assert res["checks"]["milp"]["decisions_differ"] == 0
    assert res["checks"]["milp-cold"]["max_abs_margin_diff_vs_closed_form"] < 1e-6
    # the C model's state and the FMU step differ by ~1e-9, the hybrid's S and the FMU
    # differences' by ~5e-9 (scaled)
    assert res["checks"]["closed-form-hybrid"]["max_abs_margin_diff_vs_closed_form"] < 1e-7
    assert res["checks"]["closed-form-fmu"]["max_abs_margin_diff_vs_closed_form"] < 1e-7
    assert (cfg.folder / "timing.png").stat().st_size > 10_000
    for preset in ("quick", "default", "paper"):
        assert load_preset(timing.TimingConfig, "timing", preset).preset == preset


def test_list_options_are_validated_even_when_empty() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    online_robust.OnlineRobust.add_cli(parser.add_subparsers())
    cases = (
        ("--checks", "", r"checks = \[\] is not valid; choose from: nominal, closed-form, milp"),
        ("--checks", "sound,", r"checks = \['sound', ''\] is not valid"),
        ("--disturbances", " ", r"disturbances = \[\] is not valid"),
    )
    for opt, val, msg in cases:
        args = parser.parse_args(["online-robust", opt, val])
        with pytest.raises(ConfigError, match=msg):
            online_robust.OnlineRobust.config_from_args(args)
    args = parser.parse_args(["online-robust", "--checks", "sound, nominal", "--linearizer", "fmu"])
    cfg = online_robust.OnlineRobust.config_from_args(args)
    assert cfg.checks == ("sound", "nominal") and cfg.linearizer == "fmu"
