"""Whether an FMU plays the plant it is named for: :func:`verify_fmu`, run before any work.

:class:`~plantsim.plant_config.ResolvedPlant` calls it once it knows the FMU and the parameters,
so a command given the wrong FMU stops in its first second with one line naming what differs
(an :class:`~plantsim.errors.FMUMismatchError`), instead of computing sets or training agents
for another plant. Three checks, through the binding if there is one:

1. **variables**: every state is an FMU variable of causality ``output`` (or ``local``), every
   input and disturbance one of causality ``input``;
2. **parameters**: each definition parameter the FMU keeps (by name, ``<name>_nominal``, the
   binding's name, or a disturbance input's start value) has the definition's unit wherever the
   FMU declares one (compared without spaces, dots and ``*``; ``""``, ``"1"`` and ``"-"`` all
   mean dimensionless);
3. **transitions**: from three states spread over ``X`` with inputs spread over ``U`` (one with
   a disturbance), one FMU step agrees with the definition's equations integrated over ``dt``
   (classical Runge-Kutta, substeps doubled until converged) within :data:`TOLERANCE` of each
   state's width of ``X``.

A check that passed is remembered for the process (same FMU file, model, binding, overrides), so
resolving the same plant again costs nothing.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plantsim.errors import FMUError, FMUMismatchError

__all__ = ["TOLERANCE", "same_unit", "verify_fmu"]

TOLERANCE = 1e-4
"""Largest accepted difference of one FMU step from the definition's, per state, as a fraction
of that state's width of ``X``."""

_VERIFIED: set[Any] = set()
_DIMENSIONLESS = {"", "1", "-"}


def same_unit(a: str, b: str) -> bool:
    """Whether two unit strings name the same unit (``"J/(g K)"`` and ``"J/(g.K)"`` do).

    Example:
        >>> same_unit("J/(g K)", "J/(g.K)"), same_unit("1", "-"), same_unit("1/min", "1/s")
        (True, True, False)
    """

    def norm(u: str) -> str:
        return "".join(ch for ch in str(u) if ch not in " .*\u00b7")

    na, nb = norm(a), norm(b)
    return na == nb or (na in _DIMENSIONLESS and nb in _DIMENSIONLESS)


def _description(path: Any) -> dict[str, tuple[str, str]]:
    """FMU variable name -> (causality, unit or "") from the model description."""
    from fmpy import read_model_description

    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:  # FMPy/lxml raise several private types
        raise FMUError(f"{path} is not a valid FMU: {type(e).__name__}: {e}") from e
    out: dict[str, tuple[str, str]] = {}
    for v in md.modelVariables:
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None) or ""
        out[v.name] = (str(v.causality), str(unit))
    return out


def _variable_problems(rp: Any, variables: dict[str, tuple[str, str]]) -> list[str]:
    spec, b = rp.spec, rp.binding
    wanted: list[tuple[str, str, str, tuple[str, ...]]] = []
    for n in spec.state_names:
        wanted.append(("state", n, b.state_variable(n) if b else n, ("output", "local")))
    for n in spec.input_names:
        wanted.append(("input", n, b.input_variable(n) if b else n, ("input",)))
    for n in spec.disturbance_names:
        wanted.append(("disturbance", n, b.disturbance(n).variable if b else n, ("input",)))
    problems = []
    for kind, name, var, causalities in wanted:
        shown = name if var == name else f"{name} (FMU {var})"
        if var not in variables:
            problems.append(f"{kind} {shown} is not an FMU variable")
        elif variables[var][0] not in causalities:
            problems.append(
                f"{kind} {shown} has causality {variables[var][0]!r}, not "
                f"{' or '.join(repr(c) for c in causalities)}"
            )
    return problems


def _unit_problems(rp: Any, variables: dict[str, tuple[str, str]]) -> list[str]:
    problems = []
    for prm in rp.base.parameters:
        var = rp.parameter_variables.get(prm.name)
        if var is None:
            continue  # a model-only parameter: no FMU variable to compare with
        unit = variables.get(var, ("", ""))[1]
        if unit and not same_unit(unit, prm.unit):
            problems.append(
                f"parameter {prm.name} ({var}) is in {unit!r}, the plant's in {prm.unit!r}"
            )
    return problems


def _points(
    spec: Any,
) -> list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]:
    """Three (x, u, w): spread over X and U, the last with a disturbance."""
    X, U, W = spec.X, spec.U, spec.W

    def at(box: Any, fractions: list[float]) -> NDArray[np.float64]:
        f = np.resize(np.asarray(fractions, dtype=np.float64), len(box.low))
        return np.asarray(box.lo, dtype=np.float64) + f * np.asarray(box.width, dtype=np.float64)

    w0 = np.zeros(spec.n_w)
    return [
        (at(X, [0.5]), at(U, [0.5]), w0),
        (at(X, [0.3, 0.7]), at(U, [0.25]), w0),
        (at(X, [0.7, 0.35]), at(U, [0.75]), at(W, [0.75, 0.25]) if spec.n_w else w0),
    ]


def _model_step(defn: Any, x: Any, u: Any, w: Any, dt: float) -> NDArray[np.float64]:
    """``x(dt)`` of the definition's equations: RK4, substeps doubled until two agree."""

    def rk4(n: int) -> NDArray[np.float64]:
        h, xk = dt / n, np.array(x, dtype=np.float64)
        for _ in range(n):
            k1 = defn.numpy_rhs(xk, u, w)
            k2 = defn.numpy_rhs(xk + 0.5 * h * k1, u, w)
            k3 = defn.numpy_rhs(xk + 0.5 * h * k2, u, w)
            k4 = defn.numpy_rhs(xk + h * k3, u, w)
            xk = xk + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return xk

    scale = np.asarray(defn.spec.X.width, dtype=np.float64)
    n, prev = 16, rk4(16)
    while n < 8192:
        n *= 2
        cur = rk4(n)
        if np.all(np.abs(cur - prev) <= 1e-3 * TOLERANCE * scale):
            return cur
        prev = cur
    return prev


def verify_fmu(rp: Any) -> None:
    """Raise :class:`~plantsim.errors.FMUMismatchError` unless ``rp``'s FMU plays its plant
    (a :class:`~plantsim.plant_config.ResolvedPlant`; the checks are in the module docstring).

    Example:
        >>> from plantsim.plant_config import PlantConfig, resolve_plant
        >>> verify_fmu(resolve_plant(PlantConfig()))  # the CSTR on its own FMU: passes
    """
    path = rp.fmu_path
    st = os.stat(path)
    key = (
        str(path), st.st_mtime_ns, st.st_size, rp.definition.model_hash(),
        rp.binding.sha256() if rp.binding is not None else None,
        tuple(sorted(rp.fmu_overrides.items())), tuple(rp.disturbance_nominal),
    )  # fmt: skip
    if key in _VERIFIED:
        return
    head = f"{path} does not play plant {rp.name!r}: "
    variables = _description(path)
    problems = _variable_problems(rp, variables)
    if problems:
        raise FMUMismatchError(head + "; ".join(problems))
    problems = _unit_problems(rp, variables)
    if problems:
        raise FMUMismatchError(head + "; ".join(problems))
    spec = rp.spec
    scale = np.asarray(spec.X.width, dtype=np.float64)
    try:
        plant = rp.plant()
    except FMUError as e:
        raise FMUMismatchError(head + str(e).splitlines()[0]) from e
    try:
        for x, u, w in _points(spec):
            try:
                plant.reset(x)
                got = np.asarray(plant.step(u, w), dtype=np.float64)
            except FMUError as e:
                raise FMUMismatchError(
                    head
                    + f"its step from x = {x.tolist()}, u = {u.tolist()} failed: "
                    + str(e).splitlines()[0]
                ) from e
            want = _model_step(rp.definition, x, u, w, spec.dt)
            err = np.abs(got - want) / scale
            if not np.all(err <= TOLERANCE):
                i = int(np.argmax(err))
                raise FMUMismatchError(
                    head + f"one step from x = {x.tolist()}, u = {u.tolist()}, w = {w.tolist()} "
                    f"gives {spec.state_names[i]} = {got[i]:.6g} in the FMU and {want[i]:.6g} in "
                    f"the definition (difference {err[i]:.2g} of X's width, tolerance "
                    f"{TOLERANCE:g})"
                )
    finally:
        close = getattr(plant, "close", None)
        if close is not None:
            close()
    _VERIFIED.add(key)
