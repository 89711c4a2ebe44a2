"""The closed-loop runner and its Trajectory: shapes, records, disturbances, supervisor fields."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controllers.base import Certified
from controllers.closed_loop import run_closed_loop, save_trajectories_csv, save_trajectories_npz
from plantsim.cstr import CSTR_SPEC
from plantsim.disturbance import UniformDisturbance
from plantsim.fmu_plant import cstr_plant


class ConstantController:
    def __init__(self, u: float) -> None:
        self.u = np.array([u])

    def act(self, x):
        return self.u.copy()


class CapSupervisor:
    """A stand-in supervisor: caps T_c at a limit and says so."""

    def __init__(self, cap: float) -> None:
        self.cap = cap

    def certify(self, x, u):
        if u[0] > self.cap:
            return Certified(np.array([self.cap]), True, f"Tc above {self.cap}")
        return Certified(np.asarray(u, dtype=float), False, "")


def test_trajectory_shapes_and_times() -> None:
    tr = run_closed_loop(cstr_plant(), ConstantController(300.0), [0.5, 350.0], 20)
    assert tr.t.shape == (21,) and tr.x.shape == (21, 2) and tr.u.shape == (20, 1)
    assert tr.w.shape == (20, 2) and tr.intervened.shape == (20,)
    np.testing.assert_allclose(tr.t, np.arange(21) * 0.1)  # t = k dt, no drift
    assert tr.x[0].tolist() == [0.5, 350.0]
    assert np.array_equal(tr.u_proposed, tr.u_applied) and not tr.intervened.any()


def test_runner_matches_stepping_the_plant_by_hand() -> None:
    tr = run_closed_loop(cstr_plant(), ConstantController(305.0), [0.6, 348.0], 5)
    plant = cstr_plant(x0=[0.6, 348.0])
    by_hand = [plant.step([305.0]) for _ in range(5)]
    assert np.array_equal(tr.x[1:], np.array(by_hand))


def test_supervisor_interventions_are_recorded() -> None:
    tr = run_closed_loop(
        cstr_plant(), ConstantController(312.0), [0.5, 350.0], 4, supervisor=CapSupervisor(310.0)
    )
    assert tr.intervened.all()
    assert (tr.u_proposed == 312.0).all() and (tr.u_applied == 310.0).all()
    assert tr.reasons == ("Tc above 310.0",) * 4
    assert tr.summary()["interventions"] == 4


def test_disturbances_are_seeded_and_recorded() -> None:
    dist = UniformDisturbance(CSTR_SPEC.W)
    runs = [
        run_closed_loop(
            cstr_plant(),
            ConstantController(300.0),
            [0.5, 350.0],
            10,
            disturbance=dist,
            rng=np.random.default_rng(7),
        )
        for _ in range(2)
    ]
    assert np.array_equal(runs[0].x, runs[1].x) and np.array_equal(runs[0].w, runs[1].w)
    assert CSTR_SPEC.W.contains(runs[0].w).all() and np.abs(runs[0].w).sum() > 0
    table = np.tile([0.0, 2.0], (10, 1))
    hot = run_closed_loop(
        cstr_plant(), ConstantController(300.0), [0.5, 350.0], 10, disturbance=table
    )
    nominal = run_closed_loop(cstr_plant(), ConstantController(300.0), [0.5, 350.0], 10)
    assert (hot.x[1:, 1] > nominal.x[1:, 1]).all()
    with pytest.raises(ValueError, match=r"shape \(10, 2\)"):
        run_closed_loop(
            cstr_plant(), ConstantController(300.0), [0.5, 350.0], 10, disturbance=np.zeros((3, 2))
        )


def test_violation_is_measured() -> None:
    # full heating from a hot, concentrated start ignites the reactor: it leaves X
    tr = run_closed_loop(cstr_plant(), ConstantController(315.0), [0.9, 354.0], 3)
    s = tr.summary()
    assert s["left_X"] and s["max"]["T"] > 355.0
    assert tr.max_violation() == pytest.approx((s["max"]["T"] - 355.0) / 10.0)


def test_save_csv_and_npz(tmp_path: Path) -> None:
    runs = [
        run_closed_loop(cstr_plant(), ConstantController(u), [0.5, 350.0], 3) for u in (295, 305)
    ]
    csv = save_trajectories_csv(tmp_path / "t.csv", runs)
    lines = csv.read_text().splitlines()
    assert lines[0] == "run,k,t,cA,T,Tc_proposed,Tc,w_cAf,w_Tf,intervened"
    assert len(lines) == 1 + 2 * 4
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(data[4:8, 3:5], runs[1].x)  # full precision round trip
    npz = np.load(save_trajectories_npz(tmp_path / "t.npz", runs))
    assert np.array_equal(npz["x_1"], runs[1].x) and np.array_equal(npz["u_applied_0"], runs[0].u)


def test_bad_steps() -> None:
    with pytest.raises(ValueError, match="positive integer"):
        run_closed_loop(cstr_plant(), ConstantController(300.0), [0.5, 350.0], 0)
