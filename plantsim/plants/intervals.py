"""Interval evaluation of CasADi SX expression graphs, batched over boxes with numpy.

:class:`IntervalFunction` compiles an SX :class:`casadi.Function` once — it walks the function's
instructions (``n_instructions``, ``instruction_id``, ``instruction_input``,
``instruction_output``, ``instruction_constant``) — into a list of interval operations on numpy
arrays. Evaluating it on ``n`` boxes of its inputs returns, for every output entry, an interval
``[lo, hi]`` per box that contains the exact value of the expression at *every* point of the box.

Guarantees (natural interval extension of the graph):

* **Inclusion.** For every point of the input box, the real-arithmetic value of the expression —
  with the graph's constants as the float64 numbers stored in it — lies in ``[lo, hi]``. Bounds
  are not tight in general: a variable that occurs several times in an expression is treated as
  independent at each occurrence (the dependency problem), so ranges can be wider than the true
  range, never narrower.
* **Outward rounding** by a relative inflation (cheaper in numpy than ``np.nextafter``).
  ``+ - * /`` and ``sqrt`` are correctly rounded in IEEE 754
  (error at most half an ulp, and ``ulp(v) <= 2^-52 |v|``), so a bound ``v`` is moved outward to
  ``v -/+ (2^-51 |v| + 2^-1022)``: at least one ulp beyond the exact value even after that
  subtraction is itself rounded, with the absolute term covering underflow. The library
  functions (``exp``, ``log``, ``sin``, ``cos``, ``tan``, ``tanh``, ``sinh``, ``cosh``,
  ``atan``, ``expm1``, ``log1p``, ``pow``) are not correctly rounded; assuming their error is at
  most ``TRANSCENDENTAL_ULPS`` (4) ulps, their results are moved by
  ``(2 * 4 + 2) * 2^-52 |v| + 2^-1022``. The assumption rests on the documented accuracy of
  glibc's libm (at most 1–2 ulp for these functions on x86-64), which numpy uses or betters —
  stated here, not proved. Exact operations (negation, ``fabs``, ``fmin``/``fmax``, ``sign``,
  doubling, copies) are not widened. An infinite lower (upper) bound that is ``+inf`` (``-inf``)
  after an overflow becomes NaN here: "undefined", which is conservative.
* **Domains.** Where the expression is undefined somewhere in a box — division by (or a negative
  power of) an interval that contains 0, ``log``/``sqrt`` of an interval reaching below 0,
  ``log1p`` below -1, ``pow(x, y)`` with ``x`` not strictly positive, ``tan`` across a pole — or
  where an intermediate result is NaN (e.g. ``inf - inf`` after an overflow, or a NaN input), the
  bounds of *every* output of that box are ``[-inf, +inf]``: no bound exists, and a caller such
  as the invariant-set computation rejects the box. Overflow alone gives infinite, still sound,
  bounds.
* Even functions (``sq``, ``cosh``, ``fabs``, even integer powers) and ``sin``/``cos`` account for
  interior extrema (a critical point inside the box, with a small tolerance that can only widen).

An operation outside the supported set (comparisons, ``if_else``, ``floor``, ``atan2``, calls of
other functions, ...) raises :class:`IntervalError` naming it, at construction.

Example:
    >>> import casadi as ca
    >>> x = ca.SX.sym("x")
    >>> f = IntervalFunction(ca.Function("f", [x], [x * ca.exp(-x)]))
    >>> (lo, hi), = f([[[0.0]]], [[[1.0]]])
    >>> float(lo[0, 0, 0]) <= 0.0 and float(hi[0, 0, 0]) >= 1.0 * 1.0  # [0,1] * [e^-1, 1]
    True
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.errors import IntervalError

__all__ = [
    "IntervalError",
    "IntervalFunction",
    "SUPPORTED_OPS",
    "TRANSCENDENTAL_ULPS",
    "decode",
]

TRANSCENDENTAL_ULPS = 4
"""Assumed bound, in ulps, of the error of the library functions (exp, log, sin, ...)."""

_C = 2.0**-51  # 2 relative ulps: covers the half-ulp error of one correctly rounded operation
_CT = (2 * TRANSCENDENTAL_ULPS + 2) * 2.0**-52  # library functions (error <= TRANSCENDENTAL_ULPS)
_ETA = 2.0**-1022  # smallest normal float64: covers underflow to zero or subnormals
_INF = np.inf
_TWO_PI = 2.0 * math.pi
_TRIG_MAX_ABS = 1.0e6  # beyond this |x|, sin/cos/tan ranges are not resolved: [-1, 1] or undefined
_TRIG_TOL = 1e-9  # periods; widens the test for an interior extremum (only makes bounds looser)

Interval = tuple[Any, Any]
"""``(lo, hi)``: numpy arrays of shape ``(n,)`` or float scalars (broadcast over the batch)."""


_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


# ---------------------------------------------------------------------------------------------
# Rounding
# ---------------------------------------------------------------------------------------------
def _shift(v: Any, c: float, sign: float) -> Any:
    """``v + sign * (|v| c + 2^-1022)``, in place on a fresh array where ``v`` is one (the same
    float operations, in the same order, as the scalar form)."""
    if isinstance(v, np.ndarray):
        t = np.abs(v)
        t *= c
        t += _ETA
        return np.subtract(v, t, out=t) if sign < 0 else np.add(v, t, out=t)
    return v - (abs(v) * c + _ETA) if sign < 0 else v + (abs(v) * c + _ETA)


def _dn(v: Any) -> Any:
    """Below ``v`` by 2 relative ulps and the smallest normal number: below the exact result of
    one correctly rounded operation whose float result is ``v`` (see the module docstring)."""
    return _shift(v, _C, -1.0)


def _up(v: Any) -> Any:
    """Above ``v`` (the mirror of :func:`_dn`)."""
    return _shift(v, _C, 1.0)


def _dn_t(v: Any) -> Any:
    """Below the exact value of a library function whose result is ``v`` (error assumed at most
    ``TRANSCENDENTAL_ULPS`` ulps)."""
    return _shift(v, _CT, -1.0)


def _up_t(v: Any) -> Any:
    """Above the exact value of a library function whose result is ``v``."""
    return _shift(v, _CT, 1.0)


def _nan_where(mask: Any, v: Any) -> Any:
    """``v`` with NaN where ``mask`` (marks an undefined result)."""
    return np.where(mask, np.nan, v)


# ---------------------------------------------------------------------------------------------
# Interval operations. Arguments and results are (lo, hi); NaN marks "undefined".
# ---------------------------------------------------------------------------------------------
def _add(x: Interval, y: Interval) -> Interval:
    return _dn(x[0] + y[0]), _up(x[1] + y[1])


def _sub(x: Interval, y: Interval) -> Interval:
    return _dn(x[0] - y[1]), _up(x[1] - y[0])


def _mul(x: Interval, y: Interval) -> Interval:
    a, b = x
    c, d = y
    p1, p2, p3, p4 = a * c, a * d, b * c, b * d
    lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
    hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    return _dn(lo), _up(hi)


def _mul_const(c: float) -> Callable[[Interval], Interval]:
    if c > 0.0:
        return lambda y: (_dn(c * y[0]), _up(c * y[1]))
    if c < 0.0:
        return lambda y: (_dn(c * y[1]), _up(c * y[0]))
    return lambda y: (0.0 * y[0], 0.0 * y[1])  # NaN and 0 * inf stay NaN


def _add_const(c: float) -> Callable[[Interval], Interval]:
    if c == 0.0:
        return lambda y: y
    return lambda y: (_dn(y[0] + c), _up(y[1] + c))


def _const_sub(c: float) -> Callable[[Interval], Interval]:
    return lambda y: (_dn(c - y[1]), _up(c - y[0]))


def _const_div(c: float) -> Callable[[Interval], Interval]:
    """``c / y``: monotone on each side of 0, undefined if ``y`` contains 0."""

    def op(y: Interval) -> Interval:
        a, b = y
        pen = np.where((a > 0.0) | (b < 0.0), 0.0, np.nan)
        if c > 0.0:
            return _dn(c / b) + pen, _up(c / a) + pen
        if c < 0.0:
            return _dn(c / a) + pen, _up(c / b) + pen
        return pen, pen

    return op


def _div(x: Interval, y: Interval) -> Interval:
    a, b = x
    c, d = y
    pen = np.where((c > 0.0) | (d < 0.0), 0.0, np.nan)  # NaN: the denominator contains 0
    q1, q2, q3, q4 = a / c, a / d, b / c, b / d
    lo = np.minimum(np.minimum(q1, q2), np.minimum(q3, q4))
    hi = np.maximum(np.maximum(q1, q2), np.maximum(q3, q4))
    return _dn(lo) + pen, _up(hi) + pen


def _div_by_const(c: float) -> Callable[[Interval], Interval]:
    if c == 0.0:
        return lambda y: (np.nan + 0.0 * y[0], np.nan + 0.0 * y[1])
    if c > 0.0:
        return lambda y: (_dn(y[0] / c), _up(y[1] / c))
    return lambda y: (_dn(y[1] / c), _up(y[0] / c))


def _inv(x: Interval) -> Interval:
    return _div((1.0, 1.0), x)


def _neg(x: Interval) -> Interval:
    return -x[1], -x[0]


def _twice(x: Interval) -> Interval:
    return 2.0 * x[0], 2.0 * x[1]  # exact (overflow gives inf, still sound)


def _mig_mag(x: Interval) -> Interval:
    """Smallest and largest ``|v|`` over ``[lo, hi]`` (NaN propagates)."""
    a, b = x
    return np.maximum(np.maximum(a, -b), 0.0), np.maximum(-a, b)


def _fabs(x: Interval) -> Interval:
    return _mig_mag(x)


def _sq(x: Interval) -> Interval:
    mig, mag = _mig_mag(x)
    return np.maximum(_dn(mig * mig), 0.0), _up(mag * mag)


def _sqrt(x: Interval) -> Interval:
    a, b = x
    bad = ~(a >= 0.0)
    lo = np.sqrt(np.maximum(a, 0.0))
    hi = np.sqrt(np.maximum(b, 0.0))
    return _nan_where(bad, np.maximum(_dn(lo), 0.0)), _nan_where(bad, _up(hi))


def _monotone(fn: Callable[[Any], Any], lo_min: float = -_INF, hi_max: float = _INF) -> Any:
    """Interval extension of a nondecreasing library function, clamped to its range."""

    def op(x: Interval) -> Interval:
        lo, hi = _dn_t(fn(x[0])), _up_t(fn(x[1]))
        if lo_min != -_INF:
            lo = np.maximum(lo, lo_min)
        if hi_max != _INF:
            hi = np.minimum(hi, hi_max)
        return lo, hi

    return op


_exp = _monotone(np.exp, 0.0)
_expm1 = _monotone(np.expm1, -1.0)
_tanh = _monotone(np.tanh, -1.0, 1.0)
_sinh = _monotone(np.sinh)
_atan = _monotone(np.arctan, -math.pi / 2 - 1e-15, math.pi / 2 + 1e-15)


def _log(x: Interval) -> Interval:
    a, b = x
    bad = ~(a >= 0.0)
    lo = _dn_t(np.log(np.maximum(a, 0.0)))
    hi = _up_t(np.log(np.maximum(b, 0.0)))
    return _nan_where(bad, lo), _nan_where(bad, hi)


def _log1p(x: Interval) -> Interval:
    a, b = x
    bad = ~(a >= -1.0)
    lo = _dn_t(np.log1p(np.maximum(a, -1.0)))
    hi = _up_t(np.log1p(np.maximum(b, -1.0)))
    return _nan_where(bad, lo), _nan_where(bad, hi)


def _cosh(x: Interval) -> Interval:
    mig, mag = _mig_mag(x)
    return np.maximum(_dn_t(np.cosh(mig)), 1.0), _up_t(np.cosh(mag))


def _contains_point(a: Any, b: Any, c: float, period: float) -> Any:
    """Whether ``[a, b]`` contains ``c + k * period`` for an integer ``k`` (tolerant: may say
    True for a point just outside, never False for one inside)."""
    ka = np.ceil((a - c) / period - _TRIG_TOL)
    kb = np.floor((b - c) / period + _TRIG_TOL)
    return ka <= kb


def _periodic(fn: Callable[[Any], Any], at_max: float, at_min: float) -> Any:
    """Interval extension of sin or cos (2*pi periodic, extrema at ``at_max``/``at_min``)."""

    def op(x: Interval) -> Interval:
        a, b = x
        fa, fb = fn(a), fn(b)
        lo = np.maximum(_dn_t(np.minimum(fa, fb)), -1.0)
        hi = np.minimum(_up_t(np.maximum(fa, fb)), 1.0)
        wide = (b - a >= _TWO_PI) | (np.abs(a) > _TRIG_MAX_ABS) | (np.abs(b) > _TRIG_MAX_ABS)
        hi = np.where(wide | _contains_point(a, b, at_max, _TWO_PI), 1.0, hi)
        lo = np.where(wide | _contains_point(a, b, at_min, _TWO_PI), -1.0, lo)
        nan = np.isnan(a) | np.isnan(b)
        return _nan_where(nan, lo), _nan_where(nan, hi)

    return op


_sin = _periodic(np.sin, math.pi / 2, -math.pi / 2)
_cos = _periodic(np.cos, 0.0, math.pi)


def _tan(x: Interval) -> Interval:
    a, b = x
    bad = (
        (b - a >= math.pi)
        | (np.abs(a) > _TRIG_MAX_ABS)
        | (np.abs(b) > _TRIG_MAX_ABS)
        | _contains_point(a, b, math.pi / 2, math.pi)
    )
    return _nan_where(bad, _dn_t(np.tan(a))), _nan_where(bad, _up_t(np.tan(b)))


def _sign(x: Interval) -> Interval:
    return np.sign(x[0]), np.sign(x[1])  # nondecreasing; exact


def _fmin(x: Interval, y: Interval) -> Interval:
    return np.minimum(x[0], y[0]), np.minimum(x[1], y[1])


def _fmax(x: Interval, y: Interval) -> Interval:
    return np.maximum(x[0], y[0]), np.maximum(x[1], y[1])


def _pow(x: Interval, y: Interval) -> Interval:
    """``x ** y = exp(y log x)`` for ``x > 0`` (undefined elsewhere: conservative)."""
    a, _ = x
    bad = ~(a > 0.0)
    lo, hi = _exp(_mul(y, _log(x)))
    return _nan_where(bad, lo), _nan_where(bad, hi)


def _const_pow(c: float) -> Callable[[Interval], Interval]:
    """``x ** c`` for a constant exponent ``c``."""
    if c == 0.0:
        return lambda x: (1.0 + 0.0 * x[0], 1.0 + 0.0 * x[1])
    if c == 1.0:
        return lambda x: x
    if c == 2.0:
        return _sq
    if c == 0.5:
        return _sqrt
    integer = float(c).is_integer() and abs(c) < 2.0**53
    if integer:
        n = int(c)
        even = n % 2 == 0
        if n > 0 and not even:  # odd positive: increasing on R

            def odd_pos(x: Interval) -> Interval:
                return _dn_t(np.power(x[0], c)), _up_t(np.power(x[1], c))

            return odd_pos
        if n > 0:  # even positive

            def even_pos(x: Interval) -> Interval:
                mig, mag = _mig_mag(x)
                return np.maximum(_dn_t(np.power(mig, c)), 0.0), _up_t(np.power(mag, c))

            return even_pos

        def neg_int(x: Interval) -> Interval:  # 1 / x^|n|: undefined if the box contains 0
            a, b = x
            bad = ~((a > 0.0) | (b < 0.0))
            pa, pb = np.power(a, c), np.power(b, c)
            if even:  # decreasing in |x|
                mig, mag = _mig_mag(x)
                lo, hi = np.power(mag, c), np.power(mig, c)
            else:  # decreasing on each side of 0
                lo, hi = pb, pa
            return _nan_where(bad, _dn_t(lo)), _nan_where(bad, _up_t(hi))

        return neg_int

    def real_pow(
        x: Interval,
    ) -> Interval:  # non-integer exponent: defined for x >= 0 (x > 0 if c < 0)
        a, b = x
        bad = ~(a >= 0.0) if c > 0.0 else ~(a > 0.0)
        pa = np.power(np.maximum(a, 0.0), c)
        pb = np.power(np.maximum(b, 0.0), c)
        lo, hi = (pa, pb) if c > 0.0 else (pb, pa)
        return _nan_where(bad, np.maximum(_dn_t(lo), 0.0)), _nan_where(bad, _up_t(hi))

    return real_pow


_UNARY: dict[int, Callable[[Interval], Interval]] = {
    ca.OP_NEG: _neg,
    ca.OP_TWICE: _twice,
    ca.OP_SQ: _sq,
    ca.OP_SQRT: _sqrt,
    ca.OP_EXP: _exp,
    ca.OP_EXPM1: _expm1,
    ca.OP_LOG: _log,
    ca.OP_LOG1P: _log1p,
    ca.OP_SIN: _sin,
    ca.OP_COS: _cos,
    ca.OP_TAN: _tan,
    ca.OP_TANH: _tanh,
    ca.OP_SINH: _sinh,
    ca.OP_COSH: _cosh,
    ca.OP_ATAN: _atan,
    ca.OP_FABS: _fabs,
    ca.OP_SIGN: _sign,
    ca.OP_INV: _inv,
}
_BINARY: dict[int, Callable[[Interval, Interval], Interval]] = {
    ca.OP_ADD: _add,
    ca.OP_SUB: _sub,
    ca.OP_MUL: _mul,
    ca.OP_DIV: _div,
    ca.OP_POW: _pow,
    ca.OP_FMIN: _fmin,
    ca.OP_FMAX: _fmax,
}
SUPPORTED_OPS: tuple[str, ...] = tuple(
    sorted(
        [_OP_NAMES[o] for o in (*_UNARY, *_BINARY)]
        + ["OP_CONSTPOW", "OP_ASSIGN", "OP_CONST", "OP_INPUT", "OP_OUTPUT"]
    )
)
"""Names of the CasADi operations :class:`IntervalFunction` evaluates."""


# ---------------------------------------------------------------------------------------------
# Compiled function
# ---------------------------------------------------------------------------------------------
def _identity(x: Interval) -> Interval:
    return x


_WITH_CONSTANT: dict[str, Callable[[float], Callable[[Interval], Interval]]] = {
    "mul_const": _mul_const,
    "add_const": _add_const,
    "const_sub": _const_sub,
    "const_div": _const_div,
    "div_by_const": _div_by_const,
    "const_pow": _const_pow,
}
"""The operations with a constant operand, by :func:`decode`'s kind (the value is the constant)."""

Instruction = tuple[str, Any, int, tuple[int, ...]]
"""``(kind, arg, out_register, in_registers)``, see :func:`decode`."""


def decode(f: ca.Function) -> list[Instruction]:
    """The instructions of the SX function ``f``, as interval evaluation takes them (numpy here,
    generated C in :mod:`controllers.sound_codegen`: one decoding for both).

    Kinds: ``"const"`` (arg: the value), ``"input"`` (arg: ``(input, nonzero)``), ``"output"``
    (arg: ``(output, nonzero)``; out is -1), ``"copy"``, ``"unary"`` and ``"binary"`` (arg: the
    CasADi op code, a key of the supported unary / binary operations), ``"pow"`` (a power with a
    variable exponent) and the operations with a constant operand of ``_WITH_CONSTANT``
    (arg: the constant): registers that hold a compile-time constant are tracked (CasADi reuses
    registers) so that products, sums, differences, quotients and powers with a constant take
    cheaper exact-sign paths.

    Raises:
        IntervalError: an operation outside :data:`SUPPORTED_OPS` (named, with its instruction).
    """
    program: list[Instruction] = []
    const: dict[int, float] = {}  # register -> constant value it holds right now
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        ins = tuple(int(i) for i in f.instruction_input(k))
        outs = tuple(int(i) for i in f.instruction_output(k))
        if op == ca.OP_CONST:
            value = float(f.instruction_constant(k))
            program.append(("const", value, outs[0], ()))
            const[outs[0]] = value
            continue
        if op == ca.OP_INPUT:
            program.append(("input", (ins[0], ins[1]), outs[0], ()))
            const.pop(outs[0], None)
            continue
        if op == ca.OP_OUTPUT:
            program.append(("output", (outs[0], outs[1]), -1, (ins[0],)))
            continue
        o = outs[0]
        if op == ca.OP_ASSIGN:
            program.append(("copy", None, o, (ins[0],)))
            if ins[0] in const:
                const[o] = const[ins[0]]
            else:
                const.pop(o, None)
            continue
        ca_, cb = const.get(ins[0]), const.get(ins[1]) if len(ins) > 1 else None
        entry: Instruction
        if op in _UNARY:
            entry = ("unary", op, o, (ins[0],))
        elif op == ca.OP_CONSTPOW:
            entry = ("pow", None, o, ins[:2]) if cb is None else ("const_pow", cb, o, (ins[0],))
        elif op in _BINARY:
            if op == ca.OP_MUL and cb is not None and ca_ is None:
                entry = ("mul_const", cb, o, (ins[0],))
            elif op == ca.OP_MUL and ca_ is not None and cb is None:
                entry = ("mul_const", ca_, o, (ins[1],))
            elif op == ca.OP_ADD and cb is not None and ca_ is None:
                entry = ("add_const", cb, o, (ins[0],))
            elif op == ca.OP_ADD and ca_ is not None and cb is None:
                entry = ("add_const", ca_, o, (ins[1],))
            elif op == ca.OP_SUB and cb is not None and ca_ is None:
                entry = ("add_const", -cb, o, (ins[0],))
            elif op == ca.OP_SUB and ca_ is not None and cb is None:
                entry = ("const_sub", ca_, o, (ins[1],))
            elif op == ca.OP_DIV and ca_ is not None and cb is None:
                entry = ("const_div", ca_, o, (ins[1],))
            elif op == ca.OP_DIV and cb is not None and ca_ is None:
                entry = ("div_by_const", cb, o, (ins[0],))
            else:
                entry = ("binary", op, o, ins[:2])
        else:
            name = _OP_NAMES.get(op, f"op code {op}")
            raise IntervalError(
                f"{f.name()!r}: CasADi operation {name} (instruction {k}) is not supported "
                f"by interval evaluation; supported: {', '.join(SUPPORTED_OPS)}"
            )
        program.append(entry)
        const.pop(o, None)
    return program


class IntervalFunction:
    """A CasADi SX function evaluated in interval arithmetic over batches of boxes.

    Args:
        f: an SX :class:`casadi.Function` (an MX function is expanded to SX first). Its inputs
            must be dense; outputs may be sparse (structural zeros give ``[0, 0]``).

    Raises:
        IntervalError: the graph contains an operation outside :data:`SUPPORTED_OPS` (the
            message names it and the instruction), or an input is sparse.

    Attributes:
        function: the SX function.
        n_instructions: instructions compiled.
    """

    def __init__(self, f: ca.Function) -> None:
        if not f.is_a("SXFunction"):
            try:
                f = f.expand()
            except RuntimeError as e:
                raise IntervalError(
                    f"function {f.name()!r} is not an SX function and cannot be expanded: {e}"
                ) from e
        self.function = f
        self.n_instructions = int(f.n_instructions())
        self._in_shapes = [(f.size1_in(i), f.size2_in(i)) for i in range(f.n_in())]
        for i in range(f.n_in()):
            if not f.sparsity_in(i).is_dense():
                raise IntervalError(f"input {i} ({f.name_in(i)!r}) of {f.name()!r} must be dense")
        self._out_shapes = [(f.size1_out(i), f.size2_out(i)) for i in range(f.n_out())]
        # dense (row, col) of each structural nonzero of every output
        self._out_rc = []
        for i in range(f.n_out()):
            sp = f.sparsity_out(i)
            self._out_rc.append((np.asarray(sp.row(), int), np.asarray(sp.get_col(), int)))
        self._program = self._compile(f)
        self._n_work = int(f.sz_w())
        self._dense_idx = [
            rows + cols * r
            for (r, _), (rows, cols) in zip(self._out_shapes, self._out_rc, strict=True)
        ]

    def __repr__(self) -> str:
        return (
            f"IntervalFunction({self.function.name()!r}, inputs={self._in_shapes}, "
            f"outputs={self._out_shapes}, instructions={self.n_instructions})"
        )

    @staticmethod
    def _compile(f: ca.Function) -> list[tuple[str, Any, int, tuple[int, ...]]]:
        """:func:`decode`'s instructions bound to the numpy interval operations:
        ``(kind, op, out_register, in_registers)`` with kind ``"const"`` (op is the value),
        ``"input"``, ``"output"`` (op is ``(input or output, nonzero)``), ``"unary"`` or
        ``"binary"`` (op is the function)."""
        program: list[tuple[str, Any, int, tuple[int, ...]]] = []
        for kind, arg, o, ins in decode(f):
            if kind in ("const", "input", "output"):
                program.append((kind, arg, o, ins))
            elif kind == "copy":
                program.append(("unary", _identity, o, ins))
            elif kind == "unary":
                program.append(("unary", _UNARY[arg], o, ins))
            elif kind == "binary":
                program.append(("binary", _BINARY[arg], o, ins))
            elif kind == "pow":
                program.append(("binary", _pow, o, ins))
            else:  # an operation with a constant operand
                program.append(("unary", _WITH_CONSTANT[kind](arg), o, ins))
        return program

    def __call__(
        self, lo: Sequence[ArrayLike], hi: Sequence[ArrayLike]
    ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """Bounds of every output over the boxes ``[lo[i], hi[i]]`` of the inputs.

        Args:
            lo: per input, lower bounds of shape ``(n, rows, cols)``, ``(n, rows * cols)``
                (column-major entries; for a column vector simply ``(n, rows)``) or
                ``(rows * cols,)``: one box, broadcast over the batch.
            hi: upper bounds, same shapes; ``hi >= lo`` (NaN entries are allowed: every output of
                that box then gets ``[-inf, +inf]``).

        Returns:
            Per output ``(lo, hi)``, each of shape ``(n, rows, cols)``, float64 (views in which
            every ``[:, i, j]`` is contiguous).

        Raises:
            IntervalError: wrong number of inputs, wrong shapes, or ``lo > hi`` somewhere.
        """
        n_in = len(self._in_shapes)
        if len(lo) != n_in or len(hi) != n_in:
            raise IntervalError(
                f"{self.function.name()!r} takes {n_in} inputs, got {len(lo)} lower and "
                f"{len(hi)} upper bounds"
            )
        los, his = [], []
        n = 1
        for i, ((r, c), a, b) in enumerate(zip(self._in_shapes, lo, hi, strict=True)):
            la, hb = self._flat_input(i, a, r, c), self._flat_input(i, b, r, c)
            if la.shape != hb.shape:
                raise IntervalError(
                    f"input {i}: lower bounds of shape {la.shape} and upper of {hb.shape} differ"
                )
            if la.shape[0] != 1:
                if n != 1 and la.shape[0] != n:
                    raise IntervalError(
                        f"input {i}: batch of {la.shape[0]} boxes, other inputs have {n}"
                    )
                n = la.shape[0]
            # entry-major layout: every register, input entry and output entry is a contiguous
            # (n,) array
            los.append(np.ascontiguousarray(la.T))
            his.append(np.ascontiguousarray(hb.T))
        undefined = np.zeros(n, dtype=bool)
        with np.errstate(invalid="ignore"):
            for i, (la, hb) in enumerate(zip(los, his, strict=True)):
                d = la - hb  # NaN where an endpoint is NaN
                if np.any(d > 0.0):
                    j, k = np.argwhere(d > 0.0)[0]
                    raise IntervalError(
                        f"input {i} ({self.function.name_in(i)!r}): empty box, lower bound "
                        f"{la[j, k]} > upper bound {hb[j, k]} (entry {j}, box {k})"
                    )
                undefined |= np.isnan(d).any(axis=0)
        reg: list[Any] = [None] * self._n_work
        out_lo = [np.zeros((r * c, n)) for r, c in self._out_shapes]
        out_hi = [np.zeros((r * c, n)) for r, c in self._out_shapes]
        dense_idx = self._dense_idx
        const_undefined = False
        with np.errstate(all="ignore"):
            for kind, op, o, args in self._program:
                if kind == "unary":
                    reg[o] = op(reg[args[0]])
                elif kind == "binary":
                    reg[o] = op(reg[args[0]], reg[args[1]])
                elif kind == "const":
                    reg[o] = (op, op)
                elif kind == "input":
                    i, nz = op
                    reg[o] = (los[i][nz], his[i][nz])
                else:  # output
                    i, nz = op
                    v = reg[args[0]]
                    d = dense_idx[i][nz]
                    out_lo[i][d] = v[0]
                    out_hi[i][d] = v[1]
                    gap = v[0] - v[1]  # NaN: undefined somewhere in the box
                    if isinstance(gap, np.ndarray):
                        undefined |= np.isnan(gap)
                    elif math.isnan(gap):
                        const_undefined = True
        if const_undefined:
            undefined[:] = True
        result = []
        for (r, c), a, b in zip(self._out_shapes, out_lo, out_hi, strict=True):
            if undefined.any():
                a[:, undefined] = -_INF
                b[:, undefined] = _INF
            # column-major entries (r * c, n) -> a view of shape (n, r, c), each [:, i, j]
            # contiguous
            result.append(
                (a.reshape(c, r, n).transpose(2, 1, 0), b.reshape(c, r, n).transpose(2, 1, 0))
            )
        return result

    def _flat_input(self, i: int, a: ArrayLike, r: int, c: int) -> NDArray[np.float64]:
        arr = np.asarray(a, dtype=np.float64)
        size = r * c
        if arr.ndim == 3 and arr.shape[1:] == (r, c):
            return arr.transpose(0, 2, 1).reshape(arr.shape[0], size)
        if arr.ndim == 2 and arr.shape[1] == size:
            return arr
        if arr.ndim == 1 and arr.shape[0] == size:
            return arr.reshape(1, size)
        raise IntervalError(
            f"input {i} ({self.function.name_in(i)!r}) has shape ({r}, {c}); got bounds of shape "
            f"{arr.shape} (allowed: (n, {r}, {c}), (n, {size}) or ({size},))"
        )
