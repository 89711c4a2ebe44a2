"""How a plant spec's names map onto an FMU we did not write: :class:`FMUBinding`.

A foreign FMU rarely speaks the spec's language. Its variables have other names; its states may be
outputs with ``initial="calculated"``, whose initial value is set through parameters it declares
(``cA0``, ``cB0``) rather than through start values; a disturbance may be an absolute input (the
feed concentration itself) or a deviation from nominal. An :class:`FMUBinding` says all of that
once, in a small strict JSON file:

.. code-block:: json

    {
      "inputs": {"D": "dilution_rate"},
      "disturbances": {"cAf": {"variable": "cA_feed", "mode": "absolute"}},
      "initial_state": "parameters",
      "initial_parameters": {"cA": "cA0", "cB": "cB0"},
      "parameter_names": {"k1": "k_AB", "k2": "k_BC", "k3": "k_AAD"},
      "parameters": {"rtol": 1e-10}
    }

Fields (all optional; a name left out maps to the FMU variable of the same name):

``states``, ``inputs``
    spec name -> FMU variable name.
``disturbances``
    spec name -> FMU input, as a name (absolute, nominal = its start value) or
    ``{"variable": ..., "mode": "absolute" | "deviation", "nominal": ...}``. ``absolute``: the FMU
    input receives ``nominal + w`` (``nominal``: given, else the input's start value);
    ``deviation``: it receives ``w`` itself (its start value is ignored; ``nominal`` is not
    allowed).
``initial_state``
    ``"start"`` (default): the state is written into the state variables before initialization,
    which must therefore have ``initial="exact"`` (or none) and a start value; ``"parameters"``: it
    is written into the FMU parameters ``initial_parameters`` (spec state -> FMU parameter, one
    per state), and the states are read back after initialization and must equal it.
``parameter_names``
    definition parameter -> FMU parameter, so that the model takes the FMU's values
    (:mod:`plantsim.plant_config`).
``parameters``
    FMU parameter name -> value, written into every instance at every reset (and used by the model
    for the definition parameters they map to).
``doc``
    free text (where the FMU comes from, why a value is set).

Every unknown key, unknown spec name or malformed value is a :class:`BindingError` naming it and
what is allowed. Binding an FMU (:func:`bind_fmu`, called by :class:`~plantsim.fmu_plant.FMUPlant`
and :class:`~plantsim.fmu_batch.FMUPlantBatch` given ``binding=``) checks it against the FMU:

* **errors** (it cannot work): a named variable is missing (the message lists the FMU's
  variables) or has the wrong causality; a state cannot be set before initialization and no
  parameter route is given (the message says how to give one and lists candidate parameters); an
  initial parameter also given a fixed value in ``parameters``;
* **warnings** (:class:`FMUBindingWarning`, it works): the FMU fails FMPy's model-description
  validation (e.g. PythonFMU 0.7.0 omits ``ModelStructure/InitialUnknowns``); a state is an output
  with ``initial="calculated"`` (set through its parameter, checked after initialization); an
  absolute disturbance input without start value or nominal (nominal 0).

What was applied is recorded in the plant's ``binding_applied`` (JSON-ready).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from plantsim.errors import BindingError, FMUError
from plantsim.spec import PlantSpec

if TYPE_CHECKING:
    from plantsim.fmi import FMULibrary, FMUVariable

__all__ = [
    "BindingError",
    "BoundFMU",
    "DisturbanceBinding",
    "FMUBinding",
    "FMUBindingWarning",
    "bind_fmu",
    "load_binding",
    "validation_problems",
]

INITIAL_STATE_ROUTES = ("start", "parameters")
DISTURBANCE_MODES = ("absolute", "deviation")


class FMUBindingWarning(UserWarning):
    """A quirk of a bound FMU that the binding works around (see the module docstring)."""


def _names(value: Any, what: str) -> dict[str, str]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise BindingError(f"binding {what} must be a mapping of names to names, got {value!r}")
    out: dict[str, str] = {}
    for k, v in value.items():
        if not isinstance(k, str) or not k or not isinstance(v, str) or not v:
            raise BindingError(
                f"binding {what}: {k!r} -> {v!r} must map a non-empty name to a non-empty name"
            )
        out[k] = v
    return out


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BindingError(f"binding {what} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise BindingError(f"binding {what} = {v} is not finite")
    return v


@dataclass(frozen=True)
class DisturbanceBinding:
    """How one spec disturbance reaches the FMU.

    Attributes:
        variable: the FMU input.
        mode: ``"absolute"`` (the input gets ``nominal + w``) or ``"deviation"`` (it gets ``w``).
        nominal: absolute mode only: the nominal value; None: the input's start value.
    """

    variable: str
    mode: str = "absolute"
    nominal: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.variable, str) or not self.variable:
            raise BindingError(
                f"disturbance variable must be a non-empty FMU name, got {self.variable!r}"
            )
        if self.mode not in DISTURBANCE_MODES:
            raise BindingError(
                f"disturbance {self.variable!r}: mode {self.mode!r} is not one of "
                f"{', '.join(DISTURBANCE_MODES)}"
            )
        if self.nominal is not None:
            if self.mode == "deviation":
                raise BindingError(
                    f"disturbance {self.variable!r}: a deviation input has no nominal (it "
                    "receives w itself); remove 'nominal' or use mode 'absolute'"
                )
            object.__setattr__(
                self, "nominal", _number(self.nominal, f"disturbance {self.variable} nominal")
            )

    @classmethod
    def from_value(cls, value: Any, spec_name: str) -> DisturbanceBinding:
        """From the JSON form: a name, or a mapping with ``variable``, ``mode``, ``nominal``."""
        if isinstance(value, DisturbanceBinding):
            return value
        if isinstance(value, str):
            return cls(value)
        if not isinstance(value, Mapping):
            raise BindingError(
                f"binding disturbances.{spec_name} must be an FMU input name or a mapping with "
                f"'variable', 'mode', 'nominal', got {value!r}"
            )
        allowed = ("variable", "mode", "nominal")
        unknown = [k for k in value if k not in allowed]
        if unknown:
            raise BindingError(
                f"unknown key {unknown[0]!r} in binding disturbances.{spec_name}; allowed: "
                f"{', '.join(allowed)}"
            )
        return cls(
            value.get("variable", spec_name),
            value.get("mode", "absolute"),
            value.get("nominal"),
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``nominal`` only when given)."""
        d: dict[str, Any] = {"variable": self.variable, "mode": self.mode}
        if self.nominal is not None:
            d["nominal"] = self.nominal
        return d


_FIELDS = (
    "states",
    "inputs",
    "disturbances",
    "initial_state",
    "initial_parameters",
    "parameter_names",
    "parameters",
    "doc",
)


@dataclass(frozen=True, eq=False)
class FMUBinding:
    """Spec names -> FMU variables, the initial-state route, disturbance modes, parameters.

    See the module docstring for the fields and the JSON form (:meth:`from_dict`,
    :meth:`load`); the mappings are copied, and the binding compares and hashes by
    :meth:`to_dict`.

    Raises:
        BindingError: a malformed field (the message names it and what is allowed).
    """

    states: Mapping[str, str] = field(default_factory=dict)
    inputs: Mapping[str, str] = field(default_factory=dict)
    disturbances: Mapping[str, DisturbanceBinding] = field(default_factory=dict)
    initial_state: str = "start"
    initial_parameters: Mapping[str, str] = field(default_factory=dict)
    parameter_names: Mapping[str, str] = field(default_factory=dict)
    parameters: Mapping[str, float] = field(default_factory=dict)
    doc: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "states", _names(self.states, "states"))
        object.__setattr__(self, "inputs", _names(self.inputs, "inputs"))
        if not isinstance(self.disturbances or {}, Mapping):
            raise BindingError(f"binding disturbances must be a mapping, got {self.disturbances!r}")
        dists = {
            str(k): DisturbanceBinding.from_value(v, str(k))
            for k, v in (self.disturbances or {}).items()
        }
        object.__setattr__(self, "disturbances", dists)
        if self.initial_state not in INITIAL_STATE_ROUTES:
            raise BindingError(
                f"binding initial_state {self.initial_state!r} is not one of "
                f"{', '.join(map(repr, INITIAL_STATE_ROUTES))}"
            )
        init = _names(self.initial_parameters, "initial_parameters")
        if self.initial_state == "parameters" and not init:
            raise BindingError(
                "binding initial_state 'parameters' needs initial_parameters: the FMU parameter "
                'that sets each state, e.g. {"cA": "cA0", "cB": "cB0"}'
            )
        if self.initial_state == "start" and init:
            raise BindingError(
                "binding initial_parameters are given but initial_state is 'start'; set "
                "initial_state to 'parameters' to use them"
            )
        object.__setattr__(self, "initial_parameters", init)
        object.__setattr__(self, "parameter_names", _names(self.parameter_names, "parameter_names"))
        if not isinstance(self.parameters or {}, Mapping):
            raise BindingError(f"binding parameters must be a mapping, got {self.parameters!r}")
        params = {str(k): _number(v, f"parameters.{k}") for k, v in (self.parameters or {}).items()}
        clash = sorted(set(params) & set(init.values()))
        if clash:
            raise BindingError(
                f"binding parameters {clash} set the initial state (initial_parameters); they "
                "take x0 at every reset and cannot also have a fixed value"
            )
        object.__setattr__(self, "parameters", params)
        if not isinstance(self.doc, str):
            raise BindingError(f"binding doc must be a string, got {self.doc!r}")

    # ---- JSON
    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FMUBinding:
        """From the JSON form; an unknown key raises :class:`BindingError` listing the valid
        ones."""
        if isinstance(data, FMUBinding):
            return data
        if not isinstance(data, Mapping):
            raise BindingError(f"a binding must be a mapping, got {type(data).__name__}")
        unknown = [k for k in data if k not in _FIELDS]
        if unknown:
            raise BindingError(
                f"unknown binding key {unknown[0]!r}; valid keys: {', '.join(_FIELDS)}"
            )
        return cls(**dict(data))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FMUBinding:
        """Read a binding JSON file.

        Raises:
            FileNotFoundError: no such file.
            BindingError: not valid JSON, or not a valid binding (the message names the file).
        """
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"binding file {p} does not exist")
        try:
            data = json.loads(p.read_text())
        except json.JSONDecodeError as e:
            raise BindingError(f"binding file {p} is not valid JSON: {e}") from e
        try:
            return cls.from_dict(data)
        except BindingError as e:
            raise BindingError(f"{p}: {e}") from None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (every field, defaults included)."""
        return {
            "states": dict(self.states),
            "inputs": dict(self.inputs),
            "disturbances": {k: d.to_dict() for k, d in self.disturbances.items()},
            "initial_state": self.initial_state,
            "initial_parameters": dict(self.initial_parameters),
            "parameter_names": dict(self.parameter_names),
            "parameters": dict(self.parameters),
            "doc": self.doc,
        }

    def sha256(self) -> str:
        """SHA-256 of the canonical JSON of :meth:`to_dict`."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FMUBinding) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(self.sha256())

    # ---- names
    def state_variable(self, name: str) -> str:
        """The FMU variable of spec state ``name``."""
        return self.states.get(name, name)

    def input_variable(self, name: str) -> str:
        """The FMU variable of spec input ``name``."""
        return self.inputs.get(name, name)

    def disturbance(self, name: str) -> DisturbanceBinding:
        """How spec disturbance ``name`` reaches the FMU (default: absolute, same name)."""
        return self.disturbances.get(name) or DisturbanceBinding(name)

    def parameter_variable(self, name: str) -> str:
        """The FMU parameter of definition parameter ``name``."""
        return self.parameter_names.get(name, name)

    def check_spec(self, spec: PlantSpec) -> None:
        """Raise :class:`BindingError` unless every spec name the binding uses is one of
        ``spec``'s, the initial parameters cover every state, and no two spec names share an FMU
        variable."""
        groups = (
            ("states", self.states, spec.state_names),
            ("inputs", self.inputs, spec.input_names),
            ("disturbances", self.disturbances, spec.disturbance_names),
            ("initial_parameters", self.initial_parameters, spec.state_names),
        )
        for what, mapping, names in groups:
            unknown = [k for k in mapping if k not in names]
            if unknown:
                raise BindingError(
                    f"binding {what} names {unknown[0]!r}, which is not in plant "
                    f"{spec.name!r}; its {what.split('_')[0]} are: {', '.join(names)}"
                )
        if self.initial_state == "parameters":
            missing = [n for n in spec.state_names if n not in self.initial_parameters]
            if missing:
                raise BindingError(
                    f"binding initial_parameters has no FMU parameter for state(s) "
                    f"{', '.join(missing)} (initial_state 'parameters' sets every state)"
                )
        used: dict[str, str] = {}
        for role, spec_name, var in (
            *[("state", n, self.state_variable(n)) for n in spec.state_names],
            *[("input", n, self.input_variable(n)) for n in spec.input_names],
            *[("disturbance", n, self.disturbance(n).variable) for n in spec.disturbance_names],
        ):
            if var in used:
                raise BindingError(
                    f"binding maps {used[var]} and {role} {spec_name!r} both to FMU variable "
                    f"{var!r}; each needs its own"
                )
            used[var] = f"{role} {spec_name!r}"


def load_binding(value: FMUBinding | Mapping[str, Any] | str | os.PathLike[str]) -> FMUBinding:
    """A binding from an :class:`FMUBinding`, its dict form or a JSON file path."""
    if isinstance(value, FMUBinding):
        return value
    if isinstance(value, Mapping):
        return FMUBinding.from_dict(value)
    if isinstance(value, (str, os.PathLike)):
        return FMUBinding.load(value)
    raise BindingError(
        f"a binding is an FMUBinding, a mapping or a JSON file path, got {type(value).__name__}"
    )


_VALIDATION_CACHE: dict[tuple[str, int, int], tuple[str, ...]] = {}


def validation_problems(path: str | os.PathLike[str]) -> tuple[str, ...]:
    """What FMPy's model-description validation (``fmpy validate``) finds wrong with the FMU at
    ``path`` (empty if nothing); cached per file path, size and modification time."""
    p = Path(path).resolve()
    st = p.stat()
    key = (str(p), st.st_size, st.st_mtime_ns)
    hit = _VALIDATION_CACHE.get(key)
    if hit is None:
        from fmpy.validation import validate_fmu

        try:
            hit = tuple(str(m) for m in validate_fmu(str(p)))
        except Exception as e:  # noqa: BLE001 - FMPy's validator raises several private types
            hit = (f"validation could not run: {type(e).__name__}: {e}",)
        _VALIDATION_CACHE[key] = hit
    return hit


@dataclass
class BoundFMU:
    """A binding applied to one FMU (what :class:`~plantsim.fmu_plant.FMUPlant` needs).

    Attributes:
        states, inputs, disturbances: the FMU variables (:class:`~plantsim.fmi.FMUVariable`),
            in spec order.
        initial_parameters: the FMU parameters that take ``x0`` (spec state order), or None
            (the states themselves are written).
        parameters: FMU parameter name -> value written at every reset (the binding's, then the
            caller's).
        nominal: the value each disturbance input receives at ``w = 0``.
        applied: JSON-ready record of all of the above and of the warnings raised.
    """

    states: list[FMUVariable]
    inputs: list[FMUVariable]
    disturbances: list[FMUVariable]
    initial_parameters: list[FMUVariable] | None
    parameters: dict[str, float]
    nominal: list[float]
    applied: dict[str, Any]


def bind_fmu(
    lib: FMULibrary,
    spec: PlantSpec,
    binding: FMUBinding,
    parameters: Mapping[str, float] | None = None,
) -> BoundFMU:
    """Check ``binding`` against the FMU ``lib`` (a :class:`plantsim.fmi.FMULibrary`) and
    resolve every name; warn about quirks, raise on what cannot work (module docstring).

    ``parameters`` (FMU name -> value, e.g. the user's overrides) are applied after the
    binding's own, so they win.

    Raises:
        BindingError: the binding does not fit ``spec``.
        FMUError: a variable is missing or has the wrong causality, or a state cannot be set.
    """
    binding.check_spec(spec)
    fmu = lib.path.name
    warned: list[str] = []

    def warn(msg: str) -> None:
        warned.append(msg)
        warnings.warn(f"{fmu}: {msg}", FMUBindingWarning, stacklevel=5)

    for problem in validation_problems(lib.path):
        warn(f"fails FMU validation (it still simulates; check the outputs): {problem}")
    states = [
        lib.variable(binding.state_variable(n), f"state {n}", ("output", "local"))
        for n in spec.state_names
    ]
    init_params = None
    if binding.initial_state == "parameters":
        init_params = [
            lib.variable(binding.initial_parameters[n], f"initial value of state {n}",
                         ("parameter",))
            for n in spec.state_names
        ]  # fmt: skip
        for n, v, pv in zip(spec.state_names, states, init_params, strict=True):
            if v.initial == "calculated":
                warn(
                    f"state {n} is output {v.name!r} with initial='calculated': it is set through "
                    f"parameter {pv.name!r} at reset and read back after initialization"
                )
    else:
        for n, v in zip(spec.state_names, states, strict=True):
            if v.initial not in ("exact", None) or v.start is None:
                params = [x.name for x in lib.variables.values() if x.causality == "parameter"]
                raise FMUError(
                    f"{fmu}: state {n} (FMU variable {v.name!r}, initial={v.initial!r}, "
                    f"start={v.start!r}) cannot be set before initialization. If the FMU takes "
                    "its initial state from parameters, give the binding "
                    '"initial_state": "parameters" and "initial_parameters": {"'
                    + '": "<FMU parameter>", "'.join(spec.state_names)
                    + f'": "<FMU parameter>"}}; its parameters are: {", ".join(params) or "none"}'
                )
    inputs = [
        lib.variable(binding.input_variable(n), f"input {n}", ("input",)) for n in spec.input_names
    ]
    dists, nominal, dist_applied = [], [], {}
    for n in spec.disturbance_names:
        db = binding.disturbance(n)
        v = lib.variable(db.variable, f"disturbance {n}", ("input",))
        dists.append(v)
        if db.mode == "deviation":
            nom, source = 0.0, "deviation input (receives w)"
        elif db.nominal is not None:
            nom, source = db.nominal, "binding nominal"
        elif v.start is not None:
            nom, source = v.start, "start value"
        else:
            nom, source = 0.0, "none (0.0)"
            warn(
                f"absolute disturbance input {v.name!r} has no start value and the binding no "
                "nominal: it receives 0 + w"
            )
        nominal.append(float(nom))
        dist_applied[n] = {"variable": v.name, "mode": db.mode, "nominal": float(nom),
                           "nominal_source": source}  # fmt: skip
    merged = {**binding.parameters, **dict(parameters or {})}
    for name in merged:
        lib.variable(name, "parameter", ("parameter",))  # missing -> the listing error
    if init_params is not None:
        clash = sorted(set(merged) & {v.name for v in init_params})
        if clash:
            raise FMUError(
                f"{fmu}: parameters {clash} set the initial state; they take x0 at every reset "
                "and cannot be overridden"
            )
    applied = {
        "fmu": fmu,
        "states": {n: v.name for n, v in zip(spec.state_names, states, strict=True)},
        "inputs": {n: v.name for n, v in zip(spec.input_names, inputs, strict=True)},
        "disturbances": dist_applied,
        "initial_state": binding.initial_state,
        "initial_parameters": (
            {n: v.name for n, v in zip(spec.state_names, init_params, strict=True)}
            if init_params is not None
            else {}
        ),
        "parameters_written": {k: float(v) for k, v in merged.items()},
        "warnings": warned,
        "binding_sha256": binding.sha256(),
    }
    return BoundFMU(states, inputs, dists, init_params, merged, nominal, applied)
