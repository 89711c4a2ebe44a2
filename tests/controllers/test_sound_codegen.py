"""The sound check in generated C (controllers.sound_codegen) against its numpy reference.

For the Van de Vusse plant, the CSTR's *definition* (its derived sensitivity model, not the
hand-written CSTR model) and a three-state test plant that uses every kind of operation: the
generated enclosure ``(x_c, S_c, rho, valid)`` and the check's margin, worst ``w`` and ``x_pred``
equal the numpy reference's row by row (one row per numpy call: the numpy growth bound takes its
Taylor remainder at the batch's largest norm, the C code at the row's own); the generated
interval functions give numpy's bounds, contain the point values, and ``[-inf, inf]`` where the
box leaves a domain; without a compiler the check falls back to numpy and says so once.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers import sound_codegen as sg
from controllers.safety import CSTRSensitivityModel, SoundCheck
from plantsim import native
from plantsim.invariance import CISConfig
from plantsim.plants import Parameter, PlantDefinition, get_plant
from plantsim.plants.intervals import IntervalError
from plantsim.sets import Polytope
from plantsim.spec import Box, PlantSpec, SpecError

needs_cc = pytest.mark.skipif(sg.find_compiler() is None, reason="no C compiler on PATH")
try:  # numpy's own SIMD exp/log (not libm's) run on AVX-512 CPUs
    from numpy._core._multiarray_umath import __cpu_features__ as _features

    NUMPY_AVX512F = bool(_features.get("AVX512F", False))
except ImportError:  # pragma: no cover - another numpy layout: assume the SIMD paths
    NUMPY_AVX512F = True

OPS_SPEC = PlantSpec(
    name="ops3",
    state_names=("a", "b", "c"),
    state_units=("1", "1", "1"),
    input_names=("u",),
    input_units=("1",),
    disturbance_names=("w",),
    disturbance_units=("1",),
    X=Box((0.5, 0.5, 0.5), (2.0, 2.0, 2.0)),
    U=Box((0.5,), (1.5,)),
    W=Box((-0.1,), (0.1,)),
    dt=0.1,
)


def _ops_rhs(x, u, w, p, m):  # type: ignore[no-untyped-def]
    """Products x_i f(x_j) put every function into the Jacobian (and its derivative into the
    second derivatives): sqrt, exp, log, sin, cos, tan, tanh, sinh, cosh, atan, fabs, expm1,
    log1p, pow, constant powers (odd, even, negative odd and even, real), division."""
    a, b, c = x[0], x[1], x[2]
    d0 = (
        -p.k * m.sqrt(a) + m.exp(-b) * u[0] + m.log(1.0 + a) * w[0] + m.sin(a) * m.cos(b)
        + 0.1 * b * m.fabs(a - 1.0) + c**3 - 0.2 * a + a * m.tan(0.3 * b)
    )  # fmt: skip
    d1 = (
        b * m.atan(c) + c * m.tanh(a - b) - m.sinh(0.5 * b) + m.cosh(0.2 * c) - 2.0 * b
        + b**2.5 / 4.0 + 0.01 * a * c**4 + b * a**-3
    )  # fmt: skip
    d2 = (
        a * m.expm1(0.1 * c) + c * m.log1p(a) + a**-2 + m.power(b, u[0]) - 3.0 * c
        + 1.0 / (1.0 + c * c) + w[0] * c + b * c**0.5
    )  # fmt: skip
    return d0, d1, d2


OPS = PlantDefinition(
    name="ops3",
    spec=OPS_SPEC,
    parameters=(Parameter("k", 0.7, "1", "a rate"),),
    rhs=_ops_rhs,
)
PLANTS = {"van_de_vusse": "failed", "cstr": "all", "ops3": "all"}  # the widening each runs with


def _definition(name: str) -> PlantDefinition:
    return OPS if name == "ops3" else get_plant(name)


def _region(spec: PlantSpec) -> Polytope:
    """X with one slanted facet through its centre's neighbourhood (a general polytope)."""
    box = Polytope.from_box(spec.X)
    d = np.ones(spec.n_x) / spec.X.width
    return Polytope(np.vstack([box.A, d]), np.append(box.b, d @ spec.X.center + 0.3 * spec.n_x))


def _boxes(spec: PlantSpec, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of (x, u, w): x in X with widths up to 5% of X, u a point, w over W."""
    x = spec.X.sample(rng, n)
    xh = x + rng.uniform(0.0, 0.05, (n, spec.n_x)) * spec.X.width
    u = spec.U.sample(rng, n)
    lo = np.hstack([x, u, np.broadcast_to(spec.W.lo, (n, spec.n_w))])
    hi = np.hstack([xh, u, np.broadcast_to(spec.W.hi, (n, spec.n_w))])
    return lo, hi


def _split(spec: PlantSpec, a: np.ndarray) -> list[np.ndarray]:
    return [a[:, : spec.n_x], a[:, spec.n_x : spec.n_x + spec.n_u], a[:, spec.n_x + spec.n_u :]]


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """Largest relative difference (equal entries, infinities and NaNs included, count 0)."""
    with np.errstate(all="ignore"):
        d = np.abs(a - b) / np.maximum(np.abs(b), 1e-300)
    d[(a == b) | (np.isnan(a) & np.isnan(b))] = 0.0
    return float(d.max()) if d.size else 0.0


@needs_cc
@pytest.mark.parametrize("name", list(PLANTS))
def test_enclosure_and_margin_equal_the_numpy_reference_row_by_row(name: str) -> None:
    defn = _definition(name)
    model, spec, widen = defn.sensitivity_model(), defn.spec, PLANTS[name]
    R = _region(spec)
    cfg = CISConfig()
    gen = SoundCheck(R, model, config=cfg, widen=widen)  # auto: the generated code
    ref = SoundCheck(R, model, config=cfg, widen=widen, backend="numpy")
    assert gen.backend == "generated" and ref.backend == "numpy"
    rng = np.random.default_rng(7)
    n = 300 if name != "ops3" else 100
    x, u = spec.X.sample(rng, n), spec.U.sample(rng, n)
    enc, v = gen.enclosure(x, u), gen.check(x, u)
    for i in range(n):
        r = ref.enclosure(x[i], u[i])
        rv = ref.check(x[i], u[i])
        assert enc.valid[i] == r.valid[0], i
        assert _rel(enc.x_c[i], r.x_c[0]) <= 1e-12, i
        assert _rel(enc.S_c[i], r.S_c[0]) <= 1e-12, i
        # rho adds pad_factor times the DP5(4) error estimate, a sum of nearly cancelling
        # stage terms: numpy's matmul (J_x @ S, BLAS) and the C loop differ in the last bit of
        # S_c, which that cancellation lifts to ~1e-13 relative (measured <= 7.1e-13)
        assert _rel(enc.rho[i], r.rho[0]) <= 1e-11, i
        assert _rel(v.margin[i : i + 1], rv.margin) <= 1e-12, i
        assert v.safe[i] == rv.safe[0] or abs(rv.margin[0] - gen.tolerance) < 1e-12, i
        np.testing.assert_array_equal(v.w_worst[i], rv.w_worst[0])
        assert _rel(v.x_pred[i], rv.x_pred[0]) <= 1e-12, i
    assert 0.5 < enc.valid.mean()  # mostly accepted: the comparison is not of rejections only
    assert np.all(np.isinf(enc.rho[~enc.valid])) and np.all(v.margin[~enc.valid] == -np.inf)
    # a row alone gets the numbers it gets in the batch (rows are independent in C)
    for i in range(0, n, 37):
        one = gen.check(x[i], u[i])
        assert one.margin[0] == v.margin[i] or (np.isnan(one.margin[0]) and np.isnan(v.margin[i]))


@needs_cc
@pytest.mark.parametrize("name", list(PLANTS))
def test_interval_functions_equal_numpys_and_contain_the_point_values(name: str) -> None:
    defn = _definition(name)
    model, spec = defn.sensitivity_model(), defn.spec
    g = sg.compiled(model)
    rng = np.random.default_rng(11)
    lo, hi = _boxes(spec, rng, 400)
    for ours, theirs, point in (
        (g.interval_jacobian(lo, hi), defn.interval_jacobian()(_split(spec, lo), _split(spec, hi)),
         defn.jacobian_function()),
        (g.interval_second(lo, hi),
         defn.interval_second_derivatives()(_split(spec, lo), _split(spec, hi)),
         defn.interval_second_derivatives().function),
    ):  # fmt: skip
        assert len(ours) == len(theirs)
        for (a, b), (c, d) in zip(ours, theirs, strict=True):
            assert a.shape == c.shape
            if name == "ops3" or NUMPY_AVX512F:  # numpy's float64 tanh (and with AVX-512 its
                # exp and log) is its own SIMD code, not libm's: they differ in the last bit (tanh:
                # for about a third of all inputs), which tanh' = 1 - tanh^2 lifts to ~1e-13
                np.testing.assert_allclose(a, c, rtol=1e-12, atol=0.0)
                np.testing.assert_allclose(b, d, rtol=1e-12, atol=0.0)
            else:  # the same operations on the same floats (exp, division: libm, IEEE)
                np.testing.assert_array_equal(a, c)
                np.testing.assert_array_equal(b, d)
            assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))  # no domain left here
        # every point of a box: its exact value lies inside (float evaluation, rounded)
        for _ in range(5):
            t = rng.uniform(0.0, 1.0, lo.shape)
            pts = lo + t * (hi - lo)
            xs, us, ws = _split(spec, pts)
            vals = point(xs.T, us.T, ws.T)
            for (a, b), val in zip(ours, vals, strict=True):
                r, c = a.shape[1:]
                v = np.asarray(val.full()).reshape(r, len(pts), c).transpose(1, 0, 2)
                assert np.all(a <= v) and np.all(v <= b)


@needs_cc
def test_a_box_outside_a_domain_gets_infinite_bounds_for_every_output() -> None:
    # the CSTR: k(T) = k0 exp(-E_R / T) is undefined at T = 0
    cstr = get_plant("cstr")
    g = sg.compiled(cstr.sensitivity_model())
    lo = np.array([[0.4, -1.0, 300.0, -0.1, -2.0], [0.4, 350.0, 300.0, -0.1, -2.0]])
    hi = np.array([[0.6, 1.0, 300.0, 0.1, 2.0], [0.6, 351.0, 300.0, 0.1, 2.0]])
    for ours, theirs in (
        (g.interval_jacobian(lo, hi), cstr.interval_jacobian()(_split(cstr.spec, lo),
                                                                 _split(cstr.spec, hi))),
        (g.interval_second(lo, hi), cstr.interval_second_derivatives()(_split(cstr.spec, lo),
                                                                         _split(cstr.spec, hi))),
    ):  # fmt: skip
        for (a, b), (c, d) in zip(ours, theirs, strict=True):
            assert np.all(a[0] == -np.inf) and np.all(b[0] == np.inf)  # every output
            assert np.all(np.isfinite(a[1])) and np.all(np.isfinite(b[1]))  # the other box not
            np.testing.assert_array_equal(a, c)
            np.testing.assert_array_equal(b, d)
    # the test plant: sqrt and log of a box reaching below 0; a NaN bound
    spec = OPS.spec
    g3 = sg.compiled(OPS.sensitivity_model())
    lo = np.array([[-0.5, 1.0, 1.0, 1.0, -0.1], [np.nan, 1.0, 1.0, 1.0, -0.1]])
    hi = np.array([[0.7, 1.1, 1.1, 1.0, 0.1], [0.7, 1.1, 1.1, 1.0, 0.1]])
    for (a, b), (c, d) in zip(g3.interval_jacobian(lo, hi),
                              OPS.interval_jacobian()(_split(spec, lo), _split(spec, hi)),
                              strict=True):  # fmt: skip
        assert np.all(a == -np.inf) and np.all(b == np.inf)
        np.testing.assert_array_equal(a, c)
        np.testing.assert_array_equal(b, d)
    with pytest.raises(IntervalError, match="empty box: lower bound 2.0 > upper bound 1.0"):
        g3.interval_jacobian([[2.0, 1.0, 1.0, 1.0, 0.0]], [[1.0, 1.1, 1.1, 1.0, 0.0]])
    with pytest.raises(IntervalError, match=r"shape \(n, 5\)"):
        g3.interval_jacobian([[1.0, 1.0]], [[1.0, 1.0]])


@needs_cc
def test_backend_choice_and_description() -> None:
    vdv = get_plant("van_de_vusse").sensitivity_model()
    R = Polytope.from_box(vdv.spec.X)
    check = SoundCheck(R, vdv, backend="generated", widen="failed")
    d = check.describe()
    assert d["backend"] == "generated" and d["generated"]["plant"] == "van_de_vusse"
    assert d["generated"]["flags"] == list(sg.CFLAGS)
    assert d["generated"]["source_sha256"] == sg.compiled(vdv).sha256
    # the same model gives the same source, hence the same library, within the process
    assert sg.generate_source(vdv) == sg.compiled(vdv).source
    # the paper's CSTR model keeps its hand-written C; no generated code for it
    cstr_R = Polytope.from_box(get_plant("cstr").spec.X)
    if native.optional("controllers._robust_fast") is not None:
        assert SoundCheck(cstr_R).backend == "c"
    with pytest.raises(SpecError, match="backend 'generated' needs a plant definition's"):
        SoundCheck(cstr_R, CSTRSensitivityModel(), backend="generated")
    with pytest.raises(SpecError, match="backend must be 'auto', 'c', 'generated' or 'numpy'"):
        SoundCheck(R, vdv, backend="gcc")
    with pytest.raises(SpecError, match="DerivedSensitivityModel"):
        sg.generate_source(CSTRSensitivityModel())  # type: ignore[arg-type]


def test_without_a_compiler_the_check_runs_numpy_and_says_why_once(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    vdv = get_plant("van_de_vusse").sensitivity_model()
    R = Polytope.from_box(vdv.spec.X)
    monkeypatch.setattr(sg, "find_compiler", lambda: None)
    monkeypatch.setattr(sg, "_LIBS", {})  # nothing compiled yet in this process
    monkeypatch.setattr(sg, "_noted", set())
    first, second = SoundCheck(R, vdv, widen="failed"), SoundCheck(R, vdv, widen="failed")
    assert first.backend == "numpy" and second.backend == "numpy"
    err = capsys.readouterr().err
    assert err.count("generated C code is unavailable (no C compiler found") == 1, err
    x, u = np.array([4.5, 1.25]), np.array([1.3])
    assert np.isfinite(first.check(x, u).margin[0])  # and it still checks
    with pytest.raises(sg.GeneratedCodeError, match="no C compiler found"):
        SoundCheck(R, vdv, backend="generated")
    # a compiler that fails: the reason names it and its exit status
    monkeypatch.setattr(sg, "find_compiler", lambda: "/bin/false")
    with pytest.raises(sg.GeneratedCodeError, match=r"the C compiler /bin/false failed \(exit 1\)"):
        sg.compiled(vdv)
    assert SoundCheck(R, vdv).backend == "numpy"
    assert "/bin/false failed" in capsys.readouterr().err
    # hidden like the C extensions
    monkeypatch.setenv("PLANTSIM_NATIVE_DISABLE", "controllers.sound_codegen")
    with pytest.raises(sg.GeneratedCodeError, match="hidden by PLANTSIM_NATIVE_DISABLE"):
        sg.compiled(vdv)


def test_the_generated_code_has_a_c_operation_for_every_decoded_one() -> None:
    """One decoding (plantsim.plants.intervals.decode) feeds numpy and C: every operation it can
    hand over has its C form, so no supported graph fails only in the generated backend."""
    from controllers import sound_codegen as sc
    from plantsim.plants import intervals as iv

    assert set(sc._UNARY_C) == set(iv._UNARY)
    assert set(sc._BINARY_C) == set(iv._BINARY)
