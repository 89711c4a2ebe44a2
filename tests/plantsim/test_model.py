"""The CasADi model: agrees with the Radau reference everywhere, with numpy, and with itself."""

from __future__ import annotations

import doctest
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import plantsim.model as model_module
from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC, cstr_jacobian, cstr_rhs
from plantsim.model import CasadiModel, IntegratorSettings, ModelError, cstr_model
from plantsim.reference import corners_xuw
from plantsim.spec import Box, PlantSpec, SpecError

DATA = Path(__file__).resolve().parents[1] / "data" / "radau_reference.csv"
SCALE = CSTR_SPEC.X.width  # 1 mol/L, 10 K
TOL = 1e-6 * SCALE  # |d cA| <= 1e-6 mol/L, |d T| <= 1e-5 K


@pytest.fixture(scope="module")
def model() -> CasadiModel:
    return cstr_model()


@pytest.fixture(scope="module")
def reference_rows() -> np.ndarray:
    return np.loadtxt(DATA, delimiter=",", skiprows=1, ndmin=2)


def interior_points(n: int, seed: int):
    """Points strictly inside X x U x W (so finite differences stay in U)."""
    rng = np.random.default_rng(seed)
    shrink = lambda b: (b.lo + 0.1 * b.width, b.hi - 0.1 * b.width)  # noqa: E731
    X = rng.uniform(*shrink(CSTR_SPEC.X), size=(n, 2))
    U = rng.uniform(*shrink(CSTR_SPEC.U), size=(n, 1))
    W = rng.uniform(*shrink(CSTR_SPEC.W), size=(n, 2))
    return X, U, W


def test_step_matches_radau_on_every_reference_row(model, reference_rows):
    D = reference_rows
    assert len(D) >= 2032  # random points plus all 32 corners (ignition included)
    X_next = model.step_batch(D[:, :2], D[:, 2:3], D[:, 3:5])
    err = np.abs(X_next - D[:, 5:])
    worst = int(np.argmax((err / SCALE).max(axis=1)))
    assert np.all(err <= TOL), f"max error {err.max(axis=0)} at row {worst}: {D[worst]}"


def test_single_step_equals_batch(model, reference_rows):
    D = reference_rows[[0, 1, -1]]
    X_next = model.step_batch(D[:, :2], D[:, 2:3], D[:, 3:5])
    for row, xb in zip(D, X_next, strict=True):
        np.testing.assert_allclose(model.step(row[:2], row[2:3], row[3:5]), xb, rtol=1e-12)


def test_step_batch_caches_the_map_and_handles_empty(model):
    X, U, W = interior_points(3, 0)
    model.step_batch(X, U, W)
    F = model._maps[3]
    model.step_batch(X, U)  # W = None means zeros
    assert model._maps[3] is F
    assert model.step_batch(np.empty((0, 2)), np.empty((0, 1))).shape == (0, 2)


def test_rhs_matches_numpy(model):
    X, U, W = interior_points(20, 1)
    for x, u, w in zip(X, U, W, strict=True):
        np.testing.assert_allclose(model.rhs(x, u, w), cstr_rhs(x, u, w), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(model.rhs(X[0], U[0]), cstr_rhs(X[0], U[0]), rtol=1e-12)
    out = model.rhs_function(ca.DM(X[0]), ca.DM(U[0]), ca.DM(W[0]))
    np.testing.assert_allclose(out.full().ravel(), cstr_rhs(X[0], U[0], W[0]), rtol=1e-12)


def test_rhs_jacobians_match_numpy(model):
    x, u, w = (a[0] for a in interior_points(1, 2))
    A, B, E = (m.full() for m in model.rhs_jacobian_function(x, u, w))
    Jx, Ju, Jw = cstr_jacobian(x)
    np.testing.assert_allclose(A, Jx, rtol=1e-12)
    np.testing.assert_allclose(B, Ju, rtol=1e-12)
    np.testing.assert_allclose(E, Jw, rtol=1e-12)


def test_step_jacobians_match_central_differences(model):
    h = 1e-4 * np.concatenate([CSTR_SPEC.X.width, CSTR_SPEC.U.width, CSTR_SPEC.W.width])
    X, U, W = interior_points(3, 3)
    for x, u, w in zip(X, U, W, strict=True):
        z = np.concatenate([x, u, w])
        Ad, Bd, Ed = model.jacobians(x, u, w)
        J = np.hstack([Ad, Bd, Ed])
        assert J.shape == (2, 5)
        J_fd = np.empty((2, 5))
        for j in range(5):
            e = np.zeros(5)
            e[j] = h[j]
            fp = model.step((z + e)[:2], (z + e)[2:3], (z + e)[3:])
            fm = model.step((z - e)[:2], (z - e)[2:3], (z - e)[3:])
            J_fd[:, j] = (fp - fm) / (2 * h[j])
        # compare column-wise, relative to the column's size
        col = np.maximum(np.abs(J_fd).max(axis=0), 1e-12)
        assert np.all(np.abs(J - J_fd) <= 1e-6 * col), (z, J, J_fd)


def test_step_jacobians_exist_at_every_corner(model):
    """Including ignition corners, where CasADi's own adjoint sensitivities of the step fail."""
    for x, u, w in zip(*corners_xuw(), strict=True):
        J = np.hstack(model.jacobians(x, u, w))
        assert J.shape == (2, 5) and np.all(np.isfinite(J))


def test_integrator_failure_is_a_model_error():
    m = cstr_model(max_num_steps=3)
    with pytest.raises(ModelError, match=r"step failed for x = \[1.0, 355.0\]"):
        m.step([1.0, 355.0], [315.0], [0.1, 2.0])
    with pytest.raises(ModelError, match="batch of 1 points"):
        m.step_batch([[1.0, 355.0]], [[315.0]], [[0.1, 2.0]])


def test_steady_state_of_the_paper(model):
    x_s, u_s = model.steady_state({"T": 354.98})
    assert x_s.shape == (2,) and u_s.shape == (1,)
    assert x_s[1] == 354.98
    assert abs(x_s[0] - 0.4132) <= 1e-4
    assert abs(u_s[0] - 298.68) <= 1e-2
    np.testing.assert_allclose(model.rhs(x_s, u_s), 0.0, atol=1e-9)
    # fixing the input instead finds the same point when started near it
    x2, u2 = model.steady_state({"Tc": float(u_s[0])}, guess={"cA": 0.4, "T": 355.0})
    np.testing.assert_allclose(x2, x_s, rtol=1e-9)


def test_linearization_is_consistent(model):
    x_s, u_s = model.steady_state({"T": 354.98})
    lin = model.linearize(x_s, u_s)
    np.testing.assert_allclose(lin.x_next, x_s, atol=1e-9)  # a fixed point of the step too
    Ad, Bd, Ed = model.jacobians(x_s, u_s)
    np.testing.assert_array_equal(lin.Ad, Ad)
    np.testing.assert_array_equal(lin.Bd, Bd)
    np.testing.assert_array_equal(lin.Ed, Ed)
    # At a steady state the variational equation has constant coefficients: Ad = expm(A dt) and
    # [Bd Ed] = int_0^dt expm(A s) ds [B E] (block-matrix exponential, Van Loan).
    n = 2
    G = np.hstack([lin.B, lin.E])
    M = np.zeros((n + 3, n + 3))
    M[:n, :n], M[:n, n:] = lin.A, G
    Phi = scipy.linalg.expm(M * lin.dt)
    np.testing.assert_allclose(lin.Ad, Phi[:n, :n], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.hstack([lin.Bd, lin.Ed]), Phi[:n, n:], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(lin.A, cstr_jacobian(x_s)[0], rtol=1e-12)
    with pytest.raises(ValueError):
        lin.Ad[0, 0] = 1.0  # read-only


def test_steady_state_errors(model):
    with pytest.raises(SpecError, match=r"unknown variable 'Tj'; valid names: cA, T, Tc"):
        model.steady_state({"Tj": 300.0})
    with pytest.raises(SpecError, match="unknown variable 'x'"):
        model.steady_state({"T": 350.0}, guess={"x": 1.0})
    with pytest.raises(SpecError, match="exactly 1 fixed"):
        model.steady_state({"T": 350.0, "Tc": 300.0})
    with pytest.raises(SpecError, match="not finite"):
        model.steady_state({"T": float("nan")})
    # c_A above the feed concentration cannot be a steady state: no root exists
    with pytest.raises(ModelError, match="steady state not found"):
        model.steady_state({"cA": 1.5})


def test_bad_inputs_raise_clear_errors(model):
    with pytest.raises(SpecError, match="state T = nan is not finite"):
        model.step([0.5, np.nan], [300.0])
    with pytest.raises(SpecError, match=r"state must have shape \(2,\)"):
        model.step([0.5, 350.0, 1.0], [300.0])
    with pytest.raises(SpecError, match="input Tc = 400.0 is outside"):
        model.step([0.5, 350.0], [400.0])
    with pytest.raises(SpecError, match="disturbance cAf = inf"):
        model.jacobians([0.5, 350.0], [300.0], [np.inf, 0.0])
    with pytest.raises(SpecError, match=r"states X: T = nan in row 1"):
        model.step_batch([[0.5, 350.0], [0.5, np.nan]], [[300.0], [300.0]])
    with pytest.raises(SpecError, match=r"inputs U must have shape \(2, 1\)"):
        model.step_batch([[0.5, 350.0], [0.5, 351.0]], [300.0, 300.0])
    with pytest.raises(SpecError, match=r"disturbances W must have shape \(2, 2\)"):
        model.step_batch(np.full((2, 2), 0.5), np.full((2, 1), 300.0), np.zeros((3, 2)))
    with pytest.raises(SpecError, match=r"states X must have shape \(n, 2\)"):
        model.step_batch([0.5, 350.0], [[300.0]])


def test_settings_are_checked():
    with pytest.raises(ConfigError, match="unknown setting 'rtol'.*valid settings: reltol"):
        cstr_model(rtol=1e-8)
    with pytest.raises(ConfigError, match="reltol"):
        IntegratorSettings(reltol=-1.0)
    with pytest.raises(SpecError, match="dt"):
        CasadiModel(CSTR_SPEC, model_module.cstr_rhs_symbolic, dt=0.0)


def test_generic_over_the_plant():
    """A linear scalar plant dx/dt = -x + u + w: the one-step map is known in closed form."""
    spec = PlantSpec(
        name="lag",
        state_names=("y",),
        state_units=("1",),
        input_names=("v",),
        input_units=("1",),
        disturbance_names=("d",),
        disturbance_units=("1",),
        X=Box((-1.0,), (1.0,)),
        U=Box((-1.0,), (1.0,)),
        W=Box((-0.1,), (0.1,)),
        dt=0.5,
    )
    m = CasadiModel(spec, lambda x, u, w: -x + u + w)
    a = np.exp(-0.5)
    np.testing.assert_allclose(m.step([0.3], [0.5], [0.1]), [a * 0.3 + (1 - a) * 0.6], rtol=1e-10)
    Ad, Bd, Ed = m.jacobians([0.3], [0.5])
    np.testing.assert_allclose([Ad[0, 0], Bd[0, 0], Ed[0, 0]], [a, 1 - a, 1 - a], rtol=1e-9)
    x_s, u_s = m.steady_state({"y": 0.2})
    np.testing.assert_allclose(u_s, [0.2], atol=1e-12)
    with pytest.raises(SpecError, match="rhs must return shape"):
        CasadiModel(spec, lambda x, u, w: ca.vertcat(x, u))


def test_docstring_examples():
    result = doctest.testmod(model_module, raise_on_error=False)
    assert result.failed == 0 and result.attempted > 0
