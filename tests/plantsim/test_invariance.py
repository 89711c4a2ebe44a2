"""Tests of plantsim.invariance: soundness of the enclosures, the fixed point, the certificate,
the backup table, persistence, and bad inputs.

The independent checks integrate the CSTR with scipy's Radau (a batched block-diagonal system with
the analytic Jacobian, tolerances 1e-10, agreeing with ``plantsim.reference.radau_step`` at 1e-12 to
~1e-10 K) and never call the enclosure code: a state in R passes if *some* input keeps its exact
next state in R (for every sampled disturbance, robust case).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import scipy.sparse as sparse
from scipy.integrate import solve_ivp

from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC, CSTRParameters, cstr_jacobian, cstr_rhs
from plantsim.invariance import (
    CISConfig,
    CSTREnclosureModel,
    FitConfig,
    Grid,
    InvariantSet,
    JacobianBounds,
    ModelEvaluationError,
    SetMismatchError,
    certify,
    compute_cells,
    compute_invariant_set,
    input_grid,
    load_set,
    prefix_sum,
    rect_count,
    successor_enclosures,
)
from plantsim.io import CorruptFileError
from plantsim.sets import EmptySetError, Polytope
from plantsim.spec import Box, SpecError

QUICK = CISConfig(n_cells=(64, 64), n_inputs=(31,), substeps=4, outer=False)
QUICK_FIT = FitConfig(n_directions=16, regrow_steps=1)


# ---------------------------------------------------------------------------------------------
# An independent reference: batched Radau on the numpy right-hand side
# ---------------------------------------------------------------------------------------------
def batch_radau(
    x: np.ndarray, u: np.ndarray, w: np.ndarray, dt: float = 0.1, tol: float = 1e-10
) -> np.ndarray:
    """Next states of ``n`` independent CSTRs (one block-diagonal stiff system), ``(n, 2)``."""
    n = x.shape[0]
    idx = np.arange(2 * n).reshape(n, 2)
    rows = np.repeat(idx, 2, axis=1).ravel()
    cols = np.tile(idx, (1, 2)).ravel()

    def f(t: float, y: np.ndarray) -> np.ndarray:
        return cstr_rhs(y.reshape(n, 2), u, w).ravel()

    def jac(t: float, y: np.ndarray) -> sparse.csc_matrix:
        J = cstr_jacobian(y.reshape(n, 2))[0]
        return sparse.csc_matrix((J.reshape(n, 4).ravel(), (rows, cols)), shape=(2 * n, 2 * n))

    sol = solve_ivp(f, (0.0, dt), x.ravel(), method="Radau", jac=jac, rtol=tol, atol=tol)
    assert sol.success, sol.message
    return sol.y[:, -1].reshape(n, 2)


def independent_check(
    s: InvariantSet, x: np.ndarray, ws: list[np.ndarray], fine_inputs: int = 121
) -> int:
    """Number of states in ``x`` for which no input (backup first, then a fine grid) keeps the
    Radau next state in R for every disturbance batch in ``ws`` (each of shape ``(n, 2)``)."""
    R = s.polytope
    u = s.backup_input(x)
    ok = np.ones(len(x), dtype=bool)
    for w in ws:
        ok &= R.contains(batch_radau(x, u, w))
    failed = np.flatnonzero(~ok)
    n_fail = 0
    fine = np.linspace(CSTR_SPEC.U.low[0], CSTR_SPEC.U.high[0], fine_inputs)[:, None]
    for i in failed:  # fall back to any input of a fine grid
        xi = np.repeat(x[i : i + 1], len(fine), axis=0)
        good = np.ones(len(fine), dtype=bool)
        for w in ws:
            good &= R.contains(batch_radau(xi, fine, np.repeat(w[i : i + 1], len(fine), 0)))
        n_fail += int(not good.any())
    return n_fail


def disturbance_batches(rng: np.random.Generator, n: int, n_random: int) -> list[np.ndarray]:
    """The four vertices and the centre of W (same for every state) plus random draws per state."""
    W = CSTR_SPEC.W
    out = [np.repeat(v[None, :], n, axis=0) for v in W.vertices()]
    out.append(np.zeros((n, 2)))
    out += [W.sample(rng, n) for _ in range(n_random)]
    return out


@pytest.fixture(scope="module")
def model() -> CSTREnclosureModel:
    return CSTREnclosureModel()


@pytest.fixture(scope="module")
def quick_sets(model: CSTREnclosureModel) -> tuple[InvariantSet, InvariantSet]:
    cis = compute_invariant_set(model, QUICK, QUICK_FIT)
    rcis = compute_invariant_set(model, QUICK, QUICK_FIT, robust=True, contained_in=cis.polytope)
    return cis, rcis


# ---------------------------------------------------------------------------------------------
# Building blocks
# ---------------------------------------------------------------------------------------------
def test_cstr_jacobian_bounds_contain_sampled_jacobians(model: CSTREnclosureModel) -> None:
    rng = np.random.default_rng(1)
    lo = np.column_stack([rng.uniform(-0.2, 1.0, 50), rng.uniform(330, 380, 50)])
    hi = lo + np.column_stack([rng.uniform(0, 0.3, 50), rng.uniform(0, 20, 50)])
    u = np.full((50, 1), 300.0)
    W = CSTR_SPEC.W
    J = model.jacobian_bounds(lo, hi, u, u, np.tile(W.lo, (50, 1)), np.tile(W.hi, (50, 1)))
    assert isinstance(J, JacobianBounds)
    for _ in range(20):
        x = lo + rng.uniform(size=lo.shape) * (hi - lo)
        Jx, Ju, Jw = cstr_jacobian(x)
        tol = 1e-9 * (1 + np.abs(Jx))
        assert np.all(Jx >= J.jx_lo - tol) and np.all(Jx <= J.jx_hi + tol)
        assert np.all(np.abs(Ju) <= J.ju_abs + 1e-12)
        assert np.all(np.abs(Jw) <= J.jw_abs + 1e-12)
    # the numpy right-hand side of the enclosure model is the package's one
    x = lo[:5]
    w = W.sample(rng, 5)
    np.testing.assert_allclose(model.rhs(x, u[:5], w), cstr_rhs(x, u[:5], w), rtol=1e-14)


def test_prefix_sum_counts_match_brute_force() -> None:
    rng = np.random.default_rng(2)
    mask = rng.uniform(size=(9, 7)) < 0.3
    S = prefix_sum(mask)
    lo = np.column_stack([rng.integers(0, 9, 40), rng.integers(0, 7, 40)])
    hi = np.minimum(lo + rng.integers(0, 4, (40, 2)), [8, 6])
    got = rect_count(S, lo, hi)
    want = [mask[a : c + 1, b : d + 1].sum() for (a, b), (c, d) in zip(lo, hi, strict=True)]
    np.testing.assert_array_equal(got, want)
    mask3 = rng.uniform(size=(4, 5, 6)) < 0.5
    S3 = prefix_sum(mask3)
    assert (
        rect_count(S3, np.array([[1, 0, 2]]), np.array([[3, 4, 4]]))[0] == mask3[1:4, :, 2:5].sum()
    )


def test_enclosures_contain_radau_successors(model: CSTREnclosureModel) -> None:
    """Soundness, checked independently: exact next states from random points of random cells,
    inputs and disturbances (vertices of W included) lie in their successor boxes."""
    cfg = CISConfig(n_cells=(20, 20), n_inputs=(7,), substeps=4, outer=False)
    enc = successor_enclosures(model, cfg, w_box=CSTR_SPEC.W)
    rng = np.random.default_rng(3)
    pairs = np.argwhere(enc.valid)
    pick = pairs[rng.choice(len(pairs), 300, replace=False)]
    cells, inputs = pick[:, 0], pick[:, 1]
    g = enc.grid
    x = g.centres(cells) + rng.uniform(-0.5, 0.5, (300, 2)) * g.cell_width
    x[:40] = g.centres(cells[:40]) + np.sign(rng.uniform(-1, 1, (40, 2))) * g.cell_width / 2
    u = enc.inputs[inputs]
    w = CSTR_SPEC.W.sample(rng, 300)
    w[:100] = CSTR_SPEC.W.vertices()[rng.integers(0, 4, 100)]
    y = batch_radau(x, u, w)
    lo, hi = enc.lo[cells, inputs], enc.hi[cells, inputs]
    assert np.all((y >= lo) & (y <= hi))
    # the enclosure is not absurdly loose: within a few cells of the point
    assert np.median((hi - lo) / g.cell_width, axis=0).max() < 6


def test_outer_enclosures_contain_radau_successors(model: CSTREnclosureModel) -> None:
    """The outer pass covers whole input intervals for a fixed w: check random inputs in them,
    including pairs whose tubes leave X during the step (tracked in the larger region)."""
    cfg = CISConfig(n_cells=(20, 20), n_inputs=(7,), substeps=4)
    w0 = CSTR_SPEC.W.vertices()[1]
    enc = successor_enclosures(model, cfg, w_box=Box(tuple(w0), tuple(w0)), u_interval=True)
    rng = np.random.default_rng(9)
    pairs = np.argwhere(enc.valid)
    pick = pairs[rng.choice(len(pairs), 300, replace=False)]
    cells, inputs = pick[:, 0], pick[:, 1]
    g = enc.grid
    x = g.centres(cells) + rng.uniform(-0.5, 0.5, (300, 2)) * g.cell_width
    u = enc.inputs[inputs] + rng.uniform(-1, 1, (300, 1)) * enc.u_halfwidth
    y = batch_radau(x, u, np.repeat(w0[None, :], 300, axis=0))
    assert np.all((y >= enc.lo[cells, inputs]) & (y <= enc.hi[cells, inputs]))


def test_inner_cells_are_invariant_on_their_own_boxes(quick_sets: tuple) -> None:
    """Every inner cell has a grid input whose successor box lies in the union of inner cells
    (checked by brute force over the covered cells, not the prefix sum)."""
    cis, _ = quick_sets
    enc = cis.enclosures
    g = enc.grid
    inner = cis.inner.ravel()
    rng = np.random.default_rng(4)
    for cell in rng.choice(np.flatnonzero(inner), 60, replace=False):
        ok = False
        for j in np.flatnonzero(enc.valid[cell]):
            lo, hi = enc.lo[cell, j], enc.hi[cell, j]
            if not (CSTR_SPEC.X.contains(lo) and CSTR_SPEC.X.contains(hi)):
                continue
            a = np.floor((lo - g.box.lo) / g.cell_width).astype(int)
            b = np.minimum(np.floor((hi - g.box.lo) / g.cell_width).astype(int), 63)
            if cis.inner[a[0] : b[0] + 1, a[1] : b[1] + 1].all():
                ok = True
                break
        assert ok, f"inner cell {cell} has no input keeping it inside"


# ---------------------------------------------------------------------------------------------
# The sets of the paper's CSTR (quick resolution)
# ---------------------------------------------------------------------------------------------
def test_cis_is_a_band_and_rcis_inside(quick_sets: tuple) -> None:
    cis, rcis = quick_sets
    for s in (cis, rcis):
        bb = s.polytope.bounding_box()
        assert bb.low[1] == pytest.approx(345.0) and bb.high[1] == pytest.approx(355.0)
        assert s.inner[:, 0].any() and s.inner[:, -1].any()  # cells at 345 K and at 355 K
        assert certify(s.polytope, s.enclosures).holds
    assert np.all(cis.polytope.contains(rcis.polytope.vertices(), tol=1e-9))
    assert rcis.polytope.area() < cis.polytope.area()
    assert rcis.inner.sum() < cis.inner.sum()


def test_certificate_rejects_naive_polytopes(quick_sets: tuple) -> None:
    cis, rcis = quick_sets
    assert not certify(Polytope.from_box(CSTR_SPEC.X), cis.enclosures).holds
    # the CIS polytope is not robustly invariant: the certificate sees it
    cert = certify(cis.polytope, rcis.enclosures)
    assert not cert.holds and cert.failing.size > 0
    # a polytope poking outside X is rejected even if cells look fine
    bigger = Polytope(cis.polytope.A, cis.polytope.b + 0.5)
    assert not certify(bigger, cis.enclosures).inside_x


def test_backup_table(quick_sets: tuple) -> None:
    cis, rcis = quick_sets
    rng = np.random.default_rng(5)
    for s in (cis, rcis):
        x = s.polytope.sample(rng, 200)
        u = s.backup_input(x)
        assert u.shape == (200, 1)
        assert np.all(CSTR_SPEC.U.contains(u))
        assert s.backup_input(x[0]).shape == (1,)
        k = s.backup.safe_inputs(x[0])
        assert len(k) >= 1 and k[0, 0] == s.backup_input(x[0])[0]
        assert s.backup.safe.any(axis=1).all()
    with pytest.raises(SpecError, match="outside R"):
        cis.backup_input([0.02, 354.9])
    with pytest.raises(SpecError):
        cis.backup_input([np.nan, 350.0])


def test_quick_sets_pass_the_independent_radau_check(quick_sets: tuple) -> None:
    cis, rcis = quick_sets
    rng = np.random.default_rng(6)
    x = cis.polytope.sample(rng, 400)
    assert independent_check(cis, x, [np.zeros((400, 2))]) == 0
    xr = rcis.polytope.sample(rng, 200)
    assert independent_check(rcis, xr, disturbance_batches(rng, 200, 3)) == 0


def test_independent_check_is_not_vacuous(quick_sets: tuple) -> None:
    """The Radau check does flag states that cannot be kept in R (runaway corner, low c_A)."""
    cis, _ = quick_sets

    class Always285:
        polytope = cis.polytope

        @staticmethod
        def backup_input(x: np.ndarray) -> np.ndarray:
            return np.full((len(x), 1), 285.0)

    rng = np.random.default_rng(8)
    x = np.column_stack([rng.uniform(0.0, 0.05, 20), rng.uniform(353.0, 355.0, 20)])
    assert independent_check(Always285(), x, [np.zeros((20, 2))], fine_inputs=31) == 20  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# Persistence
# ---------------------------------------------------------------------------------------------
def test_save_load_round_trip_and_mismatch(quick_sets: tuple, tmp_path) -> None:
    cis, rcis = quick_sets
    p = cis.save(tmp_path / "cis.json")
    assert (tmp_path / "cis.npz").exists()
    doc = json.loads(p.read_text())
    for key in ("polytope", "grid", "inputs", "model", "dt", "W", "model_hash", "arrays"):
        assert key in doc
    s = load_set(p, CSTR_SPEC, CSTRParameters())
    assert s.polytope == cis.polytope
    np.testing.assert_array_equal(s.inner, cis.inner)
    np.testing.assert_array_equal(s.backup.safe, cis.backup.safe)
    np.testing.assert_array_equal(s.backup.best, cis.backup.best)
    x = cis.polytope.sample(np.random.default_rng(7), 50)
    np.testing.assert_array_equal(s.backup_input(x), cis.backup_input(x))
    assert load_set(p).polytope == cis.polytope  # no expectations: integrity checks only
    with pytest.raises(SetMismatchError, match="model parameters"):
        load_set(p, CSTR_SPEC, CSTRParameters(UA=4.0e4))
    other = dataclasses.replace(CSTR_SPEC, dt=0.2)
    with pytest.raises(SetMismatchError, match="plant spec"):
        load_set(p, other, CSTRParameters())
    with pytest.raises(SetMismatchError, match="robust"):
        load_set(p, CSTR_SPEC, CSTRParameters(), robust=True)


def test_corrupt_and_partial_files_are_errors(quick_sets: tuple, tmp_path) -> None:
    cis, _ = quick_sets
    p = cis.save(tmp_path / "cis.json")
    text = p.read_text()
    p.write_text(text[: len(text) // 2])  # truncated
    with pytest.raises(CorruptFileError):
        load_set(p)
    doc = json.loads(text)
    doc["polytope"]["b"][0] += 0.01  # edited set: hash no longer matches
    p.write_text(json.dumps(doc))
    with pytest.raises(CorruptFileError, match="file_hash"):
        load_set(p)
    p.write_text("[1, 2, 3]")  # valid JSON, not a set file
    with pytest.raises(CorruptFileError):
        load_set(p)
    p.write_text(text)
    npz = tmp_path / "cis.npz"
    data = npz.read_bytes()
    npz.write_bytes(data[:-100])  # partial arrays
    with pytest.raises(CorruptFileError, match="checksum"):
        load_set(p)
    npz.unlink()
    with pytest.raises(FileNotFoundError):
        load_set(p)


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
def test_empty_set_is_a_clear_error(model: CSTREnclosureModel) -> None:
    # a hot state box with the coolant pinned cold: no input keeps T in [400, 410] K
    spec = dataclasses.replace(
        CSTR_SPEC, X=Box((0.0, 400.0), (1.0, 410.0)), U=Box((285.0,), (286.0,))
    )
    m = CSTREnclosureModel(spec=spec)
    cfg = CISConfig(n_cells=(16, 16), n_inputs=(3,), substeps=4, outer=False)
    cells = compute_cells(m, cfg)
    assert cells.is_empty and cells.inner_fraction == 0.0
    with pytest.raises(EmptySetError, match="empty"):
        compute_invariant_set(m, cfg, QUICK_FIT)


def test_degenerate_box_is_an_error() -> None:
    with pytest.raises(SpecError, match="degenerate"):
        Grid(Box((0.0, 350.0), (1.0, 350.0)), (10, 10))


def test_nan_model_is_an_error(model: CSTREnclosureModel) -> None:
    @dataclasses.dataclass(frozen=True)
    class NaNModel(CSTREnclosureModel):
        def rhs(self, x, u, w):  # type: ignore[no-untyped-def]
            out = super().rhs(x, u, w)
            out[x[:, 1] > 352.0] = np.nan
            return out

    cfg = CISConfig(n_cells=(8, 8), n_inputs=(3,), substeps=2, outer=False)
    with pytest.raises(ModelEvaluationError, match="not finite"):
        successor_enclosures(NaNModel(), cfg)


def test_config_validation() -> None:
    from plantsim.config import ConfigError, from_dict

    with pytest.raises(ConfigError, match="valid settings"):
        from_dict(CISConfig, {"n_cell": [3, 3]})
    with pytest.raises(ConfigError):
        CISConfig(pad_factor=0.5)
    with pytest.raises(ConfigError):
        FitConfig(n_directions=10)
    assert input_grid(CSTR_SPEC.U, (61,)).shape == (61, 1)


# ---------------------------------------------------------------------------------------------
# The default resolution: the done criteria (slow)
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def default_sets(model: CSTREnclosureModel) -> tuple[InvariantSet, InvariantSet]:
    cfg = CISConfig(outer=False)
    cis = compute_invariant_set(model, cfg, FitConfig())
    rcis = compute_invariant_set(model, cfg, FitConfig(), robust=True, contained_in=cis.polytope)
    return cis, rcis


@pytest.mark.slow
def test_default_sets_match_the_paper_and_pass_10000_radau_states(default_sets: tuple) -> None:
    cis, rcis = default_sets
    for s, min_fraction in ((cis, 0.85), (rcis, 0.70)):
        st = s.metadata["stats"]
        assert st["polytope_fraction_of_inner"] >= min_fraction, st
        bb = s.polytope.bounding_box()
        assert bb.low[1] == pytest.approx(345.0) and bb.high[1] == pytest.approx(355.0)
        assert s.certify().holds
    assert np.all(cis.polytope.contains(rcis.polytope.vertices(), tol=1e-9))
    rng = np.random.default_rng(2026)
    x = cis.polytope.sample(rng, 10_000)
    assert independent_check(cis, x, [np.zeros((10_000, 2))]) == 0
    xr = rcis.polytope.sample(rng, 10_000)
    assert independent_check(rcis, xr, disturbance_batches(rng, 10_000, 4)) == 0
    # and the default-resolution robust enclosures themselves, on 5,000 random pairs
    enc = rcis.enclosures
    pairs = np.argwhere(enc.valid)
    pick = pairs[rng.choice(len(pairs), 5000, replace=False)]
    cells, inputs = pick[:, 0], pick[:, 1]
    g = enc.grid
    x = g.centres(cells) + rng.uniform(-0.5, 0.5, (5000, 2)) * g.cell_width
    w = CSTR_SPEC.W.sample(rng, 5000)
    w[:2000] = CSTR_SPEC.W.vertices()[rng.integers(0, 4, 2000)]
    y = batch_radau(x, enc.inputs[inputs], w)
    assert np.all((y >= enc.lo[cells, inputs]) & (y <= enc.hi[cells, inputs]))


def test_grid_counts_name_the_setting_and_the_option_that_fixes_them() -> None:
    from plantsim.invariance.grid import check_grid_counts

    check_grid_counts(CSTR_SPEC, (64, 64), (13,))
    with pytest.raises(ConfigError) as e:
        check_grid_counts(CSTR_SPEC, (64,), (13,))
    assert str(e.value) == (
        "cis.n_cells = (64,) has 1 count(s), but plant 'cstr' has 2 (cA, T): give one count "
        "each, e.g. `--cis.n-cells 64,64`"
    )
    with pytest.raises(ConfigError, match=r"cis.n_inputs = \(13, 13\) has 2 count\(s\), but plant "
                       r"'cstr' has 1 \(Tc\).*`--cis.n-inputs 13`"):  # fmt: skip
        check_grid_counts(CSTR_SPEC, (64, 64), (13, 13))
