"""The sound check of any plant definition in generated C, compiled at run time.

:class:`controllers.safety.SoundCheck` is hand-written C for the paper's CSTR
(:mod:`controllers._robust_fast`) and the numpy reference
:func:`~controllers.safety.affine_enclosure` for everything else, whose cost is numpy's overhead on
tiny arrays. This module turns a plant definition's
:class:`~plantsim.plants.derived.DerivedSensitivityModel` into one C translation unit, compiles it
with the system C compiler and runs the check from it, one row at a time:

* **point functions** — ``F(x, u, w)`` (the definition's right-hand side traced to SX) and the
  Jacobian function the model evaluates
  (:meth:`~plantsim.plants.base.PlantDefinition.jacobian_function`), as CasADi's own generated
  C (:class:`casadi.CodeGenerator`);
* **interval functions** — the interval Jacobian and the interval second derivatives the model
  bounds its boxes with (:meth:`~plantsim.plants.base.PlantDefinition.interval_jacobian`,
  :meth:`~plantsim.plants.base.PlantDefinition.interval_second_derivatives`), generated here from
  the same SX instruction list :class:`~plantsim.plants.intervals.IntervalFunction` compiles, with
  the same choice of operation per instruction (its tracking of constant registers) and the same
  semantics operation by operation: the rounding constants of :mod:`plantsim.plants.intervals`
  (written as exact hexadecimal literals), NaN for "undefined" and ``[-inf, inf]`` for every
  output of a box where any output or input is NaN, the same domain tests and interior-extremum
  rules (``controllers/_sound_intervals.h``);
* **the algorithm** — :func:`~controllers.safety.affine_enclosure` and the margin of
  :meth:`~controllers.safety.SoundCheck.check` for ``n_x``, ``n_u``, ``n_w`` fixed at compile time,
  following the numpy reference operation by operation (``controllers/_sound_generic.h``; the
  CSTR's ``_robust_fast.c`` is the same algorithm for 2 x 2). As there, the growth bound's Taylor
  remainder is taken at each row's own norm (numpy: at the batch's largest; equal for one row,
  never larger and still a bound otherwise).

Results equal the numpy reference's up to the last bits of sums (numpy's ``matmul``, BLAS, adds in
its own order) and of the library functions where numpy has its own (its float64 ``tanh`` is SIMD
code that differs from libm's in the last bit; ``exp``, ``log``, ``sin``, ... are libm's in both
on x86-64 without AVX-512); the tests compare them row by row. The C library's functions satisfy
the same error assumption (``TRANSCENDENTAL_ULPS``) the interval rounding rests on.

Building: the source goes into a fresh private temporary directory (``tempfile.mkdtemp``, mode
0700) and is compiled with ``cc`` (else ``gcc``, ``clang``) and portable flags only
(:data:`CFLAGS`); the library is loaded with :mod:`ctypes` and the directory removed. Nothing is
cached on disk (a planted file can never be loaded); within a process one library per distinct
source is kept. Without a compiler, when compiling fails, or with ``PLANTSIM_NATIVE_DISABLE``
naming ``controllers.sound_codegen`` (or ``all``), :func:`compiled` raises
:class:`GeneratedCodeError` with the reason and ``SoundCheck(backend="auto")`` runs numpy, saying
why once on stderr (:func:`note_fallback`).

Example:
    >>> from plantsim.plants import VAN_DE_VUSSE
    >>> src = generate_source(VAN_DE_VUSSE.sensitivity_model())
    >>> "#define NX 2" in src and "void sc_check(" in src
    True
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass
from importlib import resources
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim import native
from plantsim.errors import GeneratedCodeError
from plantsim.invariance import DP_A, DP_B, DP_E, CISConfig
from plantsim.invariance.settings import enclosure_constants
from plantsim.plants import intervals as iv
from plantsim.plants.derived import DerivedSensitivityModel
from plantsim.plants.intervals import IntervalError
from plantsim.spec import PlantSpec, SpecError

__all__ = [
    "CFLAGS",
    "COMPILERS",
    "DISABLE_NAME",
    "GeneratedCodeError",
    "GeneratedModel",
    "SoundKernel",
    "applies",
    "compiled",
    "find_compiler",
    "generate_source",
    "note_fallback",
]

CFLAGS = ("-O2", "-fPIC", "-shared", "-fno-fast-math", "-ffp-contract=off")
"""The compiler flags: portable (no ``-march``), IEEE semantics, no fused multiply-add."""
COMPILERS = ("cc", "gcc", "clang")
"""The C compilers looked for on ``PATH``, in this order."""
DISABLE_NAME = "controllers.sound_codegen"
"""The name that hides the generated code in ``PLANTSIM_NATIVE_DISABLE`` (as ``all`` does)."""
COMPILE_TIMEOUT_S = 300.0

_TEMPLATES = ("_sound_intervals.h", "_sound_generic.h")


def applies(model: Any) -> bool:
    """Whether the generated code is this model's: a plant definition's
    :class:`~plantsim.plants.derived.DerivedSensitivityModel` (exactly that class, so a subclass
    with bounds of its own never runs another model's code)."""
    return type(model) is DerivedSensitivityModel


# ---------------------------------------------------------------------------------------------
# C literals
# ---------------------------------------------------------------------------------------------
def _lit(v: float) -> str:
    """An exact C literal of a float64 (hexadecimal; INFINITY / NAN for the others)."""
    v = float(v)
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    return f"({v.hex()})"


# ---------------------------------------------------------------------------------------------
# Interval functions: the instruction list of IntervalFunction as C
# ---------------------------------------------------------------------------------------------
_UNARY_C = {
    ca.OP_NEG: "iv_neg",
    ca.OP_TWICE: "iv_twice",
    ca.OP_SQ: "iv_sq",
    ca.OP_SQRT: "iv_sqrt",
    ca.OP_EXP: "iv_exp",
    ca.OP_EXPM1: "iv_expm1",
    ca.OP_LOG: "iv_log",
    ca.OP_LOG1P: "iv_log1p",
    ca.OP_SIN: "iv_sin",
    ca.OP_COS: "iv_cos",
    ca.OP_TAN: "iv_tan",
    ca.OP_TANH: "iv_tanh",
    ca.OP_SINH: "iv_sinh",
    ca.OP_COSH: "iv_cosh",
    ca.OP_ATAN: "iv_atan",
    ca.OP_FABS: "iv_fabs",
    ca.OP_SIGN: "iv_sign",
    ca.OP_INV: "iv_inv",
}
_BINARY_C = {
    ca.OP_ADD: "iv_add",
    ca.OP_SUB: "iv_sub",
    ca.OP_MUL: "iv_mul",
    ca.OP_DIV: "iv_div",
    ca.OP_POW: "iv_pow",
    ca.OP_FMIN: "iv_fmin",
    ca.OP_FMAX: "iv_fmax",
}


def _const_pow_call(c: float, a: int, o: int) -> str:
    """The C of ``_const_pow(c)`` applied to register ``a`` (the same case analysis)."""
    arg, out = f"L[{a}], H[{a}]", f"&L[{o}], &H[{o}]"
    if c == 0.0:
        return f"iv_pow_zero({arg}, {out});"
    if c == 1.0:
        return f"iv_copy({arg}, {out});"
    if c == 2.0:
        return f"iv_sq({arg}, {out});"
    if c == 0.5:
        return f"iv_sqrt({arg}, {out});"
    if float(c).is_integer() and abs(c) < 2.0**53:
        n = int(c)
        even = n % 2 == 0
        if n > 0 and not even:
            return f"iv_pow_odd({_lit(c)}, {arg}, {out});"
        if n > 0:
            return f"iv_pow_even({_lit(c)}, {arg}, {out});"
        return f"iv_pow_neg_int({_lit(c)}, {int(even)}, {arg}, {out});"
    return f"iv_pow_real({_lit(c)}, {arg}, {out});"


def _interval_c(f: ca.Function, name: str) -> tuple[str, int, int]:
    """C of ``IntervalFunction(f)`` for one box: ``name(in_lo, in_hi, out_lo, out_hi)`` with the
    inputs' entries one after the other (column-major within each) and the outputs' dense
    entries one after the other, each output row-major.

    Takes the instructions as :func:`~plantsim.plants.intervals.decode` gives them to the numpy
    code (the same operation per instruction) and mirrors :meth:`IntervalFunction.__call__`
    (NaN inputs and any NaN gap of an output make every output of the box ``[-inf, inf]``;
    structural zeros ``[0, 0]``). Returns the source, the number of input entries and of output
    entries.

    Raises:
        IntervalError: an operation outside :data:`~plantsim.plants.intervals.SUPPORTED_OPS`.
    """
    if not f.is_a("SXFunction"):
        f = f.expand()
    in_off, k = [], 0
    for i in range(f.n_in()):
        if not f.sparsity_in(i).is_dense():
            raise IntervalError(f"input {i} ({f.name_in(i)!r}) of {f.name()!r} must be dense")
        in_off.append(k)
        k += f.size1_in(i) * f.size2_in(i)
    n_in = k
    out_idx, k = [], 0
    for i in range(f.n_out()):
        sp = f.sparsity_out(i)
        cols = f.size2_out(i)
        out_idx.append([k + r * cols + c for r, c in zip(sp.row(), sp.get_col(), strict=True)])
        k += f.size1_out(i) * cols
    n_out = k
    n_work = max(int(f.sz_w()), 1)
    body: list[str] = []
    with_const = {
        "mul_const": "iv_mul_const",
        "add_const": "iv_add_const",
        "const_sub": "iv_const_sub",
        "const_div": "iv_const_div",
        "div_by_const": "iv_div_by_const",
    }
    for kind, arg, o, ins in iv.decode(f):  # the numpy code's own decoding
        if kind == "const":
            body.append(f"L[{o}] = H[{o}] = {_lit(arg)};")
            continue
        if kind == "input":
            off = in_off[arg[0]] + arg[1]
            body.append(f"L[{o}] = il[{off}]; H[{o}] = ih[{off}];")
            continue
        if kind == "output":
            d, r = out_idx[arg[0]][arg[1]], ins[0]
            body.append(f"ol[{d}] = L[{r}]; oh[{d}] = H[{r}]; if (isnan(L[{r}] - H[{r}])) und = 1;")
            continue
        a1, out = f"L[{ins[0]}], H[{ins[0]}]", f"&L[{o}], &H[{o}]"
        a2 = f"L[{ins[1]}], H[{ins[1]}]" if len(ins) > 1 else ""
        if kind == "copy":
            body.append(f"iv_copy({a1}, {out});")
        elif kind == "unary":
            body.append(f"{_UNARY_C[arg]}({a1}, {out});")
        elif kind == "binary":
            body.append(f"{_BINARY_C[arg]}({a1}, {a2}, {out});")
        elif kind == "pow":
            body.append(f"iv_pow({a1}, {a2}, {out});")
        elif kind == "const_pow":
            body.append(_const_pow_call(arg, ins[0], o))
        else:
            body.append(f"{with_const[kind]}({_lit(arg)}, {a1}, {out});")
    lines = [
        f"/* {f.name()}: {f.n_instructions()} instructions */",
        f"static void {name}(const double *il, const double *ih, double *ol, double *oh) {{",
        f"    double L[{n_work}], H[{n_work}];",
        "    int und = 0;",
        f"    for (int k = 0; k < {n_in}; k++) {{",
        "        double d = il[k] - ih[k]; /* NaN: undefined; > 0 (empty) is refused by the",
        "                                     callers of the numpy code, undefined here */",
        "        if (d != d || d > 0.0) und = 1;",
        "    }",
        f"    for (int k = 0; k < {n_out}; k++) ol[k] = oh[k] = 0.0;",
        *("    " + s for s in body),
        "    if (und)",
        f"        for (int k = 0; k < {n_out}; k++) {{",
        "            ol[k] = -INFINITY;",
        "            oh[k] = INFINITY;",
        "        }",
        "}",
        "",
    ]
    return "\n".join(lines), n_in, n_out


# ---------------------------------------------------------------------------------------------
# Point functions: CasADi's generated C
# ---------------------------------------------------------------------------------------------
def _point_functions(model: DerivedSensitivityModel) -> tuple[ca.Function, ca.Function]:
    """``F(x, u, w)`` (named ``sc_point_rhs``, dense) and the model's Jacobian function."""
    d = model.definition
    spec = model.spec
    x = ca.SX.sym("x", spec.n_x)
    u = ca.SX.sym("u", spec.n_u)
    w = ca.SX.sym("w", spec.n_w)
    rhs = ca.Function("sc_point_rhs", [x, u, w], [ca.densify(d.casadi_rhs(x, u, w))])
    return rhs, d.jacobian_function()


def _casadi_c(functions: list[ca.Function]) -> str:
    cg = ca.CodeGenerator(
        "sc_point",
        {
            "with_header": False,
            "main": False,
            "casadi_real": "double",
            "casadi_int": "long long int",
        },
    )
    for fn in functions:
        cg.add(fn)
    return str(cg.dump())


def _point_wrapper(fn: ca.Function, wrapper: str, outs: list[str], sig: str, post: str) -> str:
    n_arg, n_res = int(fn.sz_arg()), int(fn.sz_res())
    args = ", ".join(["x", "u", "w"] + ["0"] * (n_arg - 3))
    res = ", ".join(outs + ["0"] * (n_res - len(outs)))
    return f"""static void {wrapper}({sig}) {{
    const double *arg[{n_arg}] = {{{args}}};
    double *res[{n_res}] = {{{res}}};
    long long int iw[{max(int(fn.sz_iw()), 1)}];
    double wk[{max(int(fn.sz_w()), 1)}];
    {fn.name()}(arg, res, iw, wk, 0);
{post}}}
"""


# ---------------------------------------------------------------------------------------------
# The translation unit
# ---------------------------------------------------------------------------------------------
def _template(name: str) -> str:
    return resources.files("controllers").joinpath(name).read_text(encoding="utf-8")


def generate_source(model: DerivedSensitivityModel) -> str:
    """The C translation unit of ``model``'s sound check (see the module docstring).

    Raises:
        SpecError: ``model`` is not a plant definition's ``DerivedSensitivityModel``.
        IntervalError: an interval function holds an operation outside
            :data:`~plantsim.plants.intervals.SUPPORTED_OPS`.
    """
    if not applies(model):
        raise SpecError(
            "the generated sound check needs a plant definition's DerivedSensitivityModel "
            f"(PlantDefinition.sensitivity_model()), got {type(model).__name__}"
        )
    d = model.definition
    spec = model.spec
    n_x, n_u, n_w = spec.n_x, spec.n_u, spec.n_w
    rhs, jac = _point_functions(model)
    if [(jac.size1_out(i), jac.size2_out(i)) for i in range(3)] != [
        (n_x, n_x),
        (n_x, n_u),
        (n_x, n_w),
    ]:
        raise SpecError(f"{d.name}: the Jacobian function's outputs are not (A, B, E)")
    jac_c, n_in_j, n_jac = _interval_c(d.interval_jacobian().function, "iv_jac")
    iso_c, n_in_i, n_iso = _interval_c(d.interval_second_derivatives().function, "iv_iso")
    n_in = n_x + n_u + n_w
    if (n_in_j, n_in_i, n_jac, n_iso) != (
        n_in,
        n_in,
        n_x * (n_x + n_u + n_w),
        n_x * n_w + n_x**3 + n_x * n_x * n_w,
    ):
        raise SpecError(f"{d.name}: the interval functions do not have the expected shapes")
    consts = {
        "IV_C": iv._C,
        "IV_CT": iv._CT,
        "IV_ETA": iv._ETA,
        "IV_TWO_PI": iv._TWO_PI,
        "IV_PI": math.pi,
        "IV_HALF_PI": math.pi / 2,
        "IV_NEG_HALF_PI": -math.pi / 2,
        "IV_TRIG_MAX_ABS": iv._TRIG_MAX_ABS,
        "IV_TRIG_TOL": iv._TRIG_TOL,
        "IV_ATAN_LO": -math.pi / 2 - 1e-15,
        "IV_ATAN_HI": math.pi / 2 + 1e-15,
    }
    dp_a = [list(row) + [0.0] * (5 - len(row)) for row in DP_A]
    jx_post = "".join(
        f"    Jx[{i}][{j}] = A[{i + j * n_x}];\n" for i in range(n_x) for j in range(n_x)
    ) + "".join(f"    Jw[{i}][{j}] = E[{i + j * n_x}];\n" for i in range(n_x) for j in range(n_w))
    parts = [
        f"/* The sound check of plant {d.name!r} (model hash {d.model_hash()}), generated by",
        " * controllers/sound_codegen.py. Do not edit. */",
        f"#define NX {n_x}",
        f"#define NU {n_u}",
        f"#define NW {n_w}",
        f"#define N_JAC {n_jac}",
        f"#define N_ISO {n_iso}",
        *(f"#define {k} {_lit(v)}" for k, v in consts.items()),
        "",
        "/* ---- CasADi's generated point functions ---- */",
        _casadi_c([rhs, jac]),
        "",
        _point_wrapper(
            rhs,
            "pt_rhs",
            ["f"],
            "const double *x, const double *u, const double *w, double *f",
            "",
        ),
        _point_wrapper(
            jac,
            "pt_jac",
            ["A", "B", "E"],
            "const double *x, const double *u, const double *w, double Jx[NX][NX], "
            "double Jw[NX][NW]",
            jx_post,
        ).replace(
            "    const double *arg",
            f"    double A[{n_x * n_x}], B[{n_x * n_u}], E[{n_x * n_w}];\n    const double *arg",
        ),
        "/* ---- Dormand-Prince 5(4): the numpy reference's coefficients ---- */",
        "static const double DP_A[6][5] = {"
        + ", ".join("{" + ", ".join(_lit(v) for v in row) + "}" for row in dp_a)
        + "};",
        "static const double DP_B[6] = {" + ", ".join(_lit(v) for v in DP_B) + "};",
        "static const double DP_E[7] = {" + ", ".join(_lit(v) for v in DP_E) + "};",
        "",
        "/* ---- interval operations (controllers/_sound_intervals.h) ---- */",
        _template(_TEMPLATES[0]),
        "/* ---- generated interval functions ---- */",
        jac_c,
        iso_c,
        "/* ---- the algorithm (controllers/_sound_generic.h) ---- */",
        _template(_TEMPLATES[1]),
    ]
    return "\n".join(parts)


# ---------------------------------------------------------------------------------------------
# Compiling and loading
# ---------------------------------------------------------------------------------------------
def find_compiler() -> str | None:
    """The path of the first of :data:`COMPILERS` on ``PATH``, or None."""
    for name in COMPILERS:
        path = shutil.which(name)
        if path is not None:
            return path
    return None


def _disabled() -> bool:
    hidden = {s.strip() for s in os.environ.get(native.DISABLE_ENV, "").split(",") if s.strip()}
    return "all" in hidden or DISABLE_NAME in hidden


_LOCK = threading.Lock()
_LIBS: dict[str, ctypes.CDLL] = {}
_noted: set[str] = set()


def _build(source: str) -> ctypes.CDLL:
    """Compile ``source`` in a fresh private directory, load it, remove the directory."""
    cc = find_compiler()
    if cc is None:
        raise GeneratedCodeError(f"no C compiler found (looked for {', '.join(COMPILERS)} on PATH)")
    tmp = tempfile.mkdtemp(prefix="plantsim-sound-")  # mode 0700, a new name every time
    try:
        src = os.path.join(tmp, "sound.c")
        lib = os.path.join(tmp, "sound.so")
        with open(src, "w", encoding="utf-8") as fh:
            fh.write(source)
        try:
            proc = subprocess.run(
                [cc, *CFLAGS, "-o", lib, src, "-lm"],
                capture_output=True,
                text=True,
                timeout=COMPILE_TIMEOUT_S,
                check=False,
            )
        except (OSError, subprocess.TimeoutExpired) as e:
            raise GeneratedCodeError(f"running the C compiler {cc} failed: {e}") from None
        if proc.returncode != 0:
            err = (proc.stderr or proc.stdout).strip().splitlines()
            raise GeneratedCodeError(
                f"the C compiler {cc} failed (exit {proc.returncode}): " + " | ".join(err[:5])
            )
        try:
            return ctypes.CDLL(lib)
        except OSError as e:
            raise GeneratedCodeError(f"loading the compiled sound check failed: {e}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@dataclass(frozen=True)
class GeneratedModel:
    """The generated C of one model, compiled and loaded.

    Attributes:
        name: the plant's name.
        spec: the plant's spec.
        source: the C translation unit.
        sha256: its digest (the identity of the code that runs).
        compiler: the compiler's path.
        lib: the loaded library.
    """

    name: str
    spec: PlantSpec
    source: str
    sha256: str
    compiler: str
    lib: ctypes.CDLL

    def __post_init__(self) -> None:
        vp, lg, it = ctypes.c_void_p, ctypes.c_long, ctypes.c_int
        L = self.lib
        L.sc_n_params.restype = it
        L.sc_dims.restype = it
        L.sc_dims.argtypes = [it]
        L.sc_enclosure.restype = None
        L.sc_enclosure.argtypes = [vp, lg, vp, vp, vp, vp, vp, vp]
        L.sc_check.restype = None
        L.sc_check.argtypes = [vp, it, vp, vp, lg, vp, vp, vp, vp, vp, vp]
        for fn in (L.sc_iv_jac, L.sc_iv_iso):
            fn.restype = None
            fn.argtypes = [lg, vp, vp, vp, vp]
        s = self.spec
        dims = tuple(L.sc_dims(i) for i in range(3))
        if dims != (s.n_x, s.n_u, s.n_w):
            raise GeneratedCodeError(f"the loaded library has dimensions {dims}, expected "
                                     f"{(s.n_x, s.n_u, s.n_w)}")  # fmt: skip

    def _intervals(
        self, fn: Any, n_out: int, shapes: list[tuple[int, int]], lo: ArrayLike, hi: ArrayLike
    ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        s = self.spec
        size = s.n_x + s.n_u + s.n_w
        la = np.ascontiguousarray(np.atleast_2d(np.asarray(lo, dtype=np.float64)))
        ha = np.ascontiguousarray(np.atleast_2d(np.asarray(hi, dtype=np.float64)))
        if la.ndim != 2 or la.shape[1] != size or la.shape != ha.shape:
            raise IntervalError(
                f"boxes of (x, u, w) need lower and upper bounds of shape (n, {size}), got "
                f"{np.shape(lo)} and {np.shape(hi)}"
            )
        with np.errstate(invalid="ignore"):
            bad = la - ha > 0.0
        if bad.any():
            j, k = np.argwhere(bad)[0]
            raise IntervalError(
                f"empty box: lower bound {la[j, k]} > upper bound {ha[j, k]} (entry {k}, box {j})"
            )
        n = la.shape[0]
        ol, oh = np.empty((n, n_out)), np.empty((n, n_out))
        fn(n, la.ctypes.data, ha.ctypes.data, ol.ctypes.data, oh.ctypes.data)
        out, k = [], 0
        for r, c in shapes:
            out.append(
                (ol[:, k : k + r * c].reshape(n, r, c), oh[:, k : k + r * c].reshape(n, r, c))
            )
            k += r * c
        return out

    def interval_jacobian(
        self, lo: ArrayLike, hi: ArrayLike
    ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """The generated interval Jacobian over boxes of ``(x, u, w)``: ``lo``, ``hi`` of shape
        ``(n, n_x + n_u + n_w)``; per output ``A, B, E`` a ``(lo, hi)`` of shape ``(n, rows,
        cols)`` — what :meth:`~plantsim.plants.base.PlantDefinition.interval_jacobian` gives.

        Raises:
            IntervalError: wrong shapes, or ``lo > hi`` somewhere.
        """
        s = self.spec
        shapes = [(s.n_x, s.n_x), (s.n_x, s.n_u), (s.n_x, s.n_w)]
        return self._intervals(self.lib.sc_iv_jac, self.lib.sc_dims(3), shapes, lo, hi)

    def interval_second(
        self, lo: ArrayLike, hi: ArrayLike
    ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """The generated interval ``(E, Hx, Hw)`` (as
        :meth:`~plantsim.plants.base.PlantDefinition.interval_second_derivatives`), boxes as in
        :meth:`interval_jacobian`."""
        s = self.spec
        shapes = [(s.n_x, s.n_w), (s.n_x * s.n_x, s.n_x), (s.n_x * s.n_x, s.n_w)]
        return self._intervals(self.lib.sc_iv_iso, self.lib.sc_dims(4), shapes, lo, hi)


def compiled(model: DerivedSensitivityModel) -> GeneratedModel:
    """``model``'s generated sound check, compiled and loaded (once per process and source).

    Raises:
        SpecError: ``model`` is not a plant definition's ``DerivedSensitivityModel``.
        GeneratedCodeError: hidden by ``PLANTSIM_NATIVE_DISABLE``, no C compiler, or compiling
            or loading failed (the message says which and why).
    """
    if _disabled():
        raise GeneratedCodeError(f"hidden by {native.DISABLE_ENV}")
    source = generate_source(model)
    digest = hashlib.sha256(source.encode()).hexdigest()
    with _LOCK:
        lib = _LIBS.get(digest)
        if lib is None:
            lib = _build(source)
            _LIBS[digest] = lib
    return GeneratedModel(
        model.definition.name, model.spec, source, digest, find_compiler() or "", lib
    )


def note_fallback(reason: str) -> None:
    """Print one line on stderr, once per process and reason, that the sound check runs its
    numpy reference because the generated code is unavailable."""
    if reason in _noted:
        return
    _noted.add(reason)
    print(
        f"plantsim: the sound check's generated C code is unavailable ({reason}): it runs the "
        "numpy reference instead (about a hundred times slower per check)",
        file=sys.stderr,
    )


# ---------------------------------------------------------------------------------------------
# One check's constants
# ---------------------------------------------------------------------------------------------
WIDEN_CODES = {"all": 0, "failed": 1}


class SoundKernel:
    """A :class:`GeneratedModel` bound to one check's settings: the boxes, the enclosure config,
    the widening and the scaled facets ``A x <= b`` (packed once, with the numpy code's
    expressions).

    Raises:
        SpecError: an unknown ``widen``, facets of the wrong shape, or ``W`` without 0.
    """

    def __init__(
        self,
        generated: GeneratedModel,
        config: CISConfig,
        A: NDArray[np.float64],
        b: NDArray[np.float64],
        widen: str = "all",
    ) -> None:
        if widen not in WIDEN_CODES:
            raise SpecError(f"widen must be one of {', '.join(WIDEN_CODES)}, got {widen!r}")
        spec = generated.spec
        W = spec.W
        if not np.all((W.lo <= 0.0) & (W.hi >= 0.0)):
            raise SpecError(f"the disturbance box must contain w = 0, got {W}")
        self.generated = generated
        self.spec = spec
        self._params = np.ascontiguousarray(
            np.concatenate([*enclosure_constants(spec, config), [WIDEN_CODES[widen]]]),
            dtype=np.float64,
        )
        if self._params.size != generated.lib.sc_n_params():
            raise GeneratedCodeError(
                f"the library takes {generated.lib.sc_n_params()} settings, got {self._params.size}"
            )
        self._A = np.ascontiguousarray(A, dtype=np.float64)
        self._b = np.ascontiguousarray(b, dtype=np.float64)
        if self._A.ndim != 2 or self._A.shape[1] != spec.n_x or self._b.shape != (len(self._A),):
            raise SpecError(
                f"facets must be A (c, {spec.n_x}) and b (c,), got {self._A.shape}, {self._b.shape}"
            )
        self._c = len(self._A)
        if self._c < 1:
            raise SpecError("the region needs at least one facet, got none")
        self._p = (self._params.ctypes.data, self._A.ctypes.data, self._b.ctypes.data)
        self._enclose = generated.lib.sc_enclosure
        self._check = generated.lib.sc_check

    def enclosure(
        self, x: NDArray[np.float64], u: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """``(x_c, S_c, rho, valid)`` of validated rows ``x`` ``(n, n_x)``, ``u`` ``(n, n_u)``."""
        s = self.spec
        xa, ua = np.ascontiguousarray(x, np.float64), np.ascontiguousarray(u, np.float64)
        n = len(xa)
        xc, Sc, rho = np.empty((n, s.n_x)), np.empty((n, s.n_x, s.n_w)), np.empty((n, s.n_x))
        valid = np.empty(n, dtype=np.uint8)
        self._enclose(
            self._p[0], n, xa.ctypes.data, ua.ctypes.data, xc.ctypes.data, Sc.ctypes.data,
            rho.ctypes.data, valid.ctypes.data,
        )  # fmt: skip
        return xc, Sc, rho, valid.astype(bool)

    def check(
        self, x: NDArray[np.float64], u: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """``(margin, x_pred, w_worst, valid)`` of validated rows (as ``SoundCheck.check``)."""
        s = self.spec
        xa, ua = np.ascontiguousarray(x, np.float64), np.ascontiguousarray(u, np.float64)
        n = len(xa)
        margin, xp, w = np.empty(n), np.empty((n, s.n_x)), np.empty((n, s.n_w))
        valid = np.empty(n, dtype=np.uint8)
        p = self._p
        self._check(
            p[0], self._c, p[1], p[2], n, xa.ctypes.data, ua.ctypes.data, margin.ctypes.data,
            xp.ctypes.data, w.ctypes.data, valid.ctypes.data,
        )  # fmt: skip
        return margin, xp, w, valid.astype(bool)

    def describe(self) -> dict[str, Any]:
        """Provenance: the plant, the source's digest, the compiler and its flags."""
        g = self.generated
        return {
            "plant": g.name,
            "source_sha256": g.sha256,
            "compiler": g.compiler,
            "flags": list(CFLAGS),
        }
