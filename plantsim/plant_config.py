"""Which plant a command runs on: a registered plant definition, the FMU that plays it, parameters.

A study, ``plantsim sets compute`` and ``plantsim demo`` never build "the CSTR" by hand; they
resolve a :class:`PlantConfig` (part of their own config, ``--plant`` / ``--fmu`` / ``--param`` on
the command line) into a :class:`ResolvedPlant`, which makes everything that must agree:

- the **plant** (FMU instances: :meth:`ResolvedPlant.plant`, :meth:`ResolvedPlant.batch`),
- the **model** (:meth:`ResolvedPlant.model`, the CasADi one-step map) and the **set model**
  (:meth:`ResolvedPlant.enclosure_model`, for invariant sets),
- the **provenance** every result file records (:meth:`ResolvedPlant.provenance`): plant name,
  FMU path and SHA-256, the parameters the model uses, the ones written into the FMU, model hash,
  and the software the result was made with (:func:`software_provenance`: Python and library
  versions, which C extensions are built and the network kernels' instruction-set paths).

Parameters. The FMU's own start values are the truth: the model takes every parameter the FMU
declares from its model description, and only the values the user overrides
(``PlantConfig.parameters``) are written into the FMU at reset — the toolkit never overwrites an
FMU's parameters behind the user's back. A definition parameter that is one of the FMU's
disturbance *inputs* (the CSTR's feed ``cAf``, ``Tf``) is the nominal value of that input: its
start value, or the override. A definition parameter the FMU does not know is a model-only
parameter (recorded as such).

Example:
    >>> rp = resolve_plant(PlantConfig(parameters={"UA": 40_000.0}))
    >>> rp.parameters["UA"], rp.fmu_overrides
    (40000.0, {'UA': 40000.0})
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from plantsim.config import ConfigError

__all__ = [
    "LIBRARIES",
    "PlantConfig",
    "ResolvedPlant",
    "resolve_plant",
    "file_sha256",
    "check_set_for",
    "software_provenance",
]

LIBRARIES = (
    "numpy",
    "torch",
    "stable-baselines3",
    "gymnasium",
    "fmpy",
    "casadi",
    "pyomo",
    "highspy",
)
"""The distributions whose versions :func:`software_provenance` records (beside Python's)."""


def software_provenance() -> dict[str, Any]:
    """What every result file records about the software it was made with (JSON-ready).

    ``versions``: Python, plantsim and each of :data:`LIBRARIES` (from the installed
    distributions' metadata, so nothing heavy is imported; ``None`` for one not installed);
    ``native``: :func:`plantsim.native.status` (which C extensions are built, the network
    kernels' instruction-set paths).

    Example:
        >>> s = software_provenance()
        >>> sorted(s) == ["native", "versions"] and s["versions"]["python"].count(".") == 2
        True
    """
    import platform
    from importlib import metadata

    from plantsim import __version__, native

    versions: dict[str, str | None] = {"python": platform.python_version(), "plantsim": __version__}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {"versions": versions, "native": native.status()}


@dataclass(frozen=True)
class PlantConfig:
    """The plant a command runs on.

    Attributes:
        name: a registered plant (``plantsim.plants.available_plants()``), e.g. ``"cstr"``, or
            a route to one of your own (:mod:`plantsim.plants.routes`): ``path/to/my_plant.py``
            (stored as an absolute path, so every worker process loads the same file),
            ``package.module:NAME`` or an installed ``plantsim.plants`` entry point.
        fmu: the FMU that plays it; empty: the plant's default (``PlantDefaults.fmu``:
            ``$PLANTSIM_CSTR_FMU`` or ``build/fmu/CSTR.fmu`` for the CSTR), else the FMU
            generated from its definition, ``build/fmu/<name>.fmu`` (the folder
            ``$PLANTSIM_FMU_DIR`` if set), built when missing or older than the definition. A
            relative path is taken from the current folder, then the project root.
        parameters: overrides by parameter name, applied to the FMU at every reset and to the
            model; every other parameter comes from the FMU's start values.
        binding: how the plant's names map onto a foreign FMU (:mod:`plantsim.binding`): a
            binding JSON file (relative: from the project root) or its dict form; empty: none
            (the FMU uses the spec's names, as our own builds do).
    """

    name: str = "cstr"
    fmu: str = ""
    parameters: dict[str, float] = field(default_factory=dict)
    binding: str | dict[str, Any] = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"plant name must be a non-empty string, got {self.name!r}")
        from plantsim.plants.routes import absolute_file_route

        object.__setattr__(self, "name", absolute_file_route(self.name))
        params = dict(self.parameters or {})
        for k, v in params.items():
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise ConfigError(f"plant parameter {k} = {v!r} is not a number") from None
            if fv != fv or fv in (float("inf"), float("-inf")):
                raise ConfigError(f"plant parameter {k} = {v!r} is not finite")
            params[k] = fv
        object.__setattr__(self, "parameters", params)
        if isinstance(self.binding, Mapping):
            from plantsim.binding import BindingError, FMUBinding

            try:  # a malformed inline binding fails here, not at first use
                FMUBinding.from_dict(self.binding)
            except BindingError as e:
                raise ConfigError(f"plant binding: {e}") from None
            object.__setattr__(self, "binding", dict(self.binding))
        elif not isinstance(self.binding, str):
            raise ConfigError(
                f"plant binding must be a binding JSON path or a mapping, got {self.binding!r}"
            )

    @property
    def is_default(self) -> bool:
        """Whether this is the paper's CSTR on its own FMU with no overrides."""
        return self == PlantConfig()

    def command_options(self) -> str:
        """The command-line options that name this plant (``--plant``, ``--fmu``, ``--binding``,
        ``--param``), shell-quoted; empty for the paper's CSTR.

        Example:
            >>> PlantConfig(parameters={"UA": 40000.0}).command_options()
            '--plant cstr --param UA=40000'
        """
        import shlex

        if self.is_default:
            return ""
        parts = ["--plant", self.name]
        if self.fmu:
            parts += ["--fmu", self.fmu]
        if self.binding:
            parts += ["--binding", self.binding]
        for k, v in sorted(self.parameters.items()):
            parts += ["--param", f"{k}={v:g}"]
        return " ".join(shlex.quote(p) for p in parts)

    @property
    def label(self) -> str:
        """A readable folder name: ``cstr``, ``cstr-UA40000``, ``van_de_vusse-myplant.fmu``...
        (a plant given by a route is named by its definition's name)."""
        from plantsim.plants import get_plant

        parts = [self.name if self.name.isidentifier() else get_plant(self.name).name]
        parts += [f"{k}{v:g}" for k, v in sorted(self.parameters.items())]
        if self.fmu:
            parts.append(Path(self.fmu).name)
        if self.binding:
            from plantsim.binding import FMUBinding

            b = self.binding
            parts.append(
                Path(b).stem
                if isinstance(b, str)
                else f"binding{FMUBinding.from_dict(b).sha256()[:8]}"
            )
        return "-".join(parts).replace("/", "_").replace(" ", "_")

    def results_root(self) -> Path:
        """Where a command's results go by default: ``results`` for the paper's CSTR, else
        ``results/plants/<label>`` (so another plant never overwrites the CSTR's results)."""
        return Path("results") if self.is_default else Path("results") / "plants" / self.label


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _default_fmu(defn: Any) -> Path:
    """The FMU that plays ``defn`` when none is named: its ``defaults.fmu`` (the CSTR's
    hand-written one), else the FMU generated from it, built on demand
    (:func:`plantsim.fmu_build.plant_fmu`)."""
    if defn.defaults.fmu is not None:
        return Path(defn.defaults.fmu())
    from plantsim.fmu_build import plant_fmu

    return plant_fmu(defn)


def _resolve_path(text: str, what: str = "file") -> Path:
    """An input file: absolute as given; relative, from the current folder, then the project
    (:func:`plantsim.io.resolve_input`; the error lists every absolute path tried)."""
    from plantsim.io import resolve_input

    return resolve_input(text, what=what)


@dataclass(frozen=True)
class _FMUVariables:
    parameters: dict[str, float]
    inputs: dict[str, float]


def _fmu_variables(path: Path) -> _FMUVariables:
    """Start values of the FMU's Real parameters and inputs, from its model description."""
    from fmpy import read_model_description

    from plantsim.fmu_plant import FMUError

    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:  # FMPy/lxml raise several private types
        raise FMUError(f"{path} is not a valid FMU: {type(e).__name__}: {e}") from e
    params: dict[str, float] = {}
    inputs: dict[str, float] = {}
    for v in md.modelVariables:
        if v.type != "Real" or v.start is None:
            continue
        if v.causality == "parameter":
            params[v.name] = float(v.start)
        elif v.causality == "input":
            inputs[v.name] = float(v.start)
    return _FMUVariables(params, inputs)


class ResolvedPlant:
    """A :class:`PlantConfig` made concrete: definition with the FMU's parameters, FMU, hashes.

    Before anything else uses it, the FMU is verified against the definition
    (:func:`plantsim.fmu_check.verify_fmu`: variables, parameter units, a few one-step
    transitions), and an override outside its parameter's declared range is refused by name
    (``verify=False`` skips the FMU check, for tools that only read the FMU's description).

    Raises:
        ConfigError: an unknown parameter, or an override outside its range.
        FMUMismatchError: the FMU does not play this plant (the message names what differs).
    """

    def __init__(self, config: PlantConfig, *, verify: bool = True) -> None:
        from plantsim.plants import get_plant

        self.config = config
        base = get_plant(config.name)
        self.base = base
        names = [p.name for p in base.parameters]
        unknown = sorted(set(config.parameters) - set(names))
        if unknown:
            raise ConfigError(
                f"plant {base.name!r} has no parameter {', '.join(unknown)}; "
                f"its parameters are: {', '.join(names)}"
            )
        for p in base.parameters:  # out-of-range overrides fail here, by name, before any work
            if p.name in config.parameters and p.range_problem(config.parameters[p.name]):
                raise ConfigError(
                    f"plant {base.name!r}: {p.range_problem(config.parameters[p.name])}"
                )
        self.fmu_path = _resolve_path(config.fmu, "FMU file") if config.fmu else _default_fmu(base)
        if not self.fmu_path.exists():
            raise FileNotFoundError(f"FMU file {self.fmu_path} does not exist")
        fmu = _fmu_variables(self.fmu_path)
        spec = base.spec
        # a binding (plantsim.binding) renames the FMU's parameters and disturbance inputs
        self.binding, self.binding_source = _load_binding(config.binding)
        binding = self.binding
        values: dict[str, float] = {}
        sources: dict[str, str] = {}
        where: dict[str, str] = {}  # definition parameter -> the FMU variable that keeps it
        overrides: dict[str, float] = {}
        absolute: set[str] = set()
        for p in base.parameters:
            # where the FMU keeps this parameter: a parameter of the same name, one named
            # "<name>_nominal" (our generated FMUs, whose disturbance input of that name is the
            # deviation w), or the start value of an absolute disturbance input (nominal + w)
            own = binding.parameter_variable(p.name) if binding else p.name
            fmu_name = next((n for n in (own, f"{p.name}_nominal") if n in fmu.parameters), None)
            dist_input, dist_nominal = _absolute_input(binding, p.name, spec)
            if fmu_name is not None:
                values[p.name] = fmu.parameters[fmu_name]
                sources[p.name] = f"fmu start value ({fmu_name})"
                where[p.name] = fmu_name
                if binding is not None and fmu_name in binding.parameters:
                    values[p.name] = binding.parameters[fmu_name]
                    sources[p.name] = f"binding ({fmu_name})"
                if p.name in config.parameters:
                    overrides[fmu_name] = config.parameters[p.name]
            elif (
                binding is not None
                and dist_input is not None
                and (dist_input in fmu.inputs or dist_nominal is not None)
            ):
                if dist_nominal is None:
                    values[p.name] = fmu.inputs[dist_input]
                    sources[p.name] = f"fmu input start value ({dist_input}, disturbance nominal)"
                    where[p.name] = dist_input
                else:
                    values[p.name] = dist_nominal
                    sources[p.name] = f"binding nominal ({dist_input})"
                absolute.add(p.name)
            elif p.name in fmu.inputs and p.name in spec.disturbance_names:
                values[p.name] = fmu.inputs[p.name]
                sources[p.name] = "fmu input start value (disturbance nominal)"
                where[p.name] = p.name
                absolute.add(p.name)
            else:
                values[p.name] = float(p.value)
                sources[p.name] = "definition (model only)"
            if p.name in config.parameters:
                values[p.name] = config.parameters[p.name]
                sources[p.name] = "override"
        nominal = [
            values[n] if n in absolute else fmu.inputs.get(n, 0.0) for n in spec.disturbance_names
        ]
        if binding is not None:
            nominal = [_bound_nominal(binding, n, values, absolute, fmu.inputs)
                       for n in spec.disturbance_names]  # fmt: skip
        self.disturbance_nominal = nominal
        self.parameters = values
        self.parameter_sources = sources
        self.parameter_variables = where
        self.fmu_overrides = overrides
        self.definition = base.with_parameters(**values)
        self.spec = self.definition.spec
        if verify:
            from plantsim.fmu_check import verify_fmu

            verify_fmu(self)

    @property
    def name(self) -> str:
        """The plant's registered name (the definition's, also for a plant given by a route)."""
        return self.base.name

    @cached_property
    def fmu_sha256(self) -> str:
        """SHA-256 of the FMU file."""
        return file_sha256(self.fmu_path)

    def plant(self, x0: Any = None) -> Any:
        """One FMU instance (an :class:`~plantsim.fmu_plant.FMUPlant`)."""
        from plantsim.fmu_plant import FMUPlant

        return FMUPlant(
            self.fmu_path, self.spec, parameters=self.fmu_overrides or None,
            disturbance_nominal=self.disturbance_nominal, x0=x0, binding=self.binding,
        )  # fmt: skip

    def batch(self, n: int) -> Any:
        """``n`` FMU instances (an :class:`~plantsim.fmu_batch.FMUPlantBatch`)."""
        from plantsim.fmu_batch import FMUPlantBatch

        return FMUPlantBatch(
            self.fmu_path, n, spec=self.spec, parameters=self.fmu_overrides or None,
            disturbance_nominal=self.disturbance_nominal, binding=self.binding,
        )  # fmt: skip

    def model(self, **tolerances: Any) -> Any:
        """The CasADi model (:class:`~plantsim.model.CasadiModel`) with these parameters."""
        return self.definition.casadi_model(**tolerances)

    def enclosure_model(self) -> Any:
        """The model the invariant-set computation uses (sound interval Jacobians): the
        plant's ``defaults.set_model`` (the CSTR's hand-derived
        :class:`~plantsim.invariance.CSTREnclosureModel`, exact Jacobian ranges) with these
        parameters, else the definition's automatically derived one.
        """
        make = self.definition.defaults.set_model
        return make(self.definition) if make is not None else self.definition.enclosure_model()

    def provenance(self) -> dict[str, Any]:
        """What every result file records about the plant (JSON-ready), and under
        ``"software"`` the software it was made with (:func:`software_provenance`)."""
        return {
            "name": self.name,
            "fmu": str(self.fmu_path),
            "fmu_sha256": self.fmu_sha256,
            "parameters": dict(self.parameters),
            "parameter_sources": dict(self.parameter_sources),
            "fmu_overrides": dict(self.fmu_overrides),
            "model_hash": self.definition.model_hash(),
            "set_model": self.enclosure_model().to_dict(),
            "software": software_provenance(),
        } | (
            {}
            if self.binding is None
            else {
                "binding": {
                    "source": self.binding_source,
                    "sha256": self.binding.sha256(),
                    **self.binding.to_dict(),
                }
            }
        )

    def load_set(self, path: str | os.PathLike[str], *, robust: bool | None) -> Any:
        """Load an (R)CIS file and refuse it unless it was computed for this plant and kind."""
        from plantsim.invariance import load_invariant_set

        inv = load_invariant_set(_resolve_path(str(path), "set file"))
        check_set_for(inv, self, robust=robust, path=str(path))
        return inv

    def __repr__(self) -> str:
        return f"ResolvedPlant({self.name!r}, fmu={str(self.fmu_path)!r})"


def _load_binding(value: str | Mapping[str, Any]) -> tuple[Any, str | None]:
    """``(FMUBinding, source)`` for a config's binding (a JSON path or a dict), ``(None, None)``
    for none; the source is the resolved path or ``"inline"``."""
    if not value:
        return None, None
    from plantsim.binding import load_binding

    if isinstance(value, Mapping):
        return load_binding(value), "inline"
    path = _resolve_path(value)
    return load_binding(path), str(path)


def _absolute_input(binding: Any, name: str, spec: Any) -> tuple[str | None, float | None]:
    """``(FMU input, nominal or None)`` if the binding makes disturbance ``name`` an absolute
    input, else ``(None, None)``."""
    if binding is None or name not in spec.disturbance_names:
        return None, None
    db = binding.disturbance(name)
    return (db.variable, db.nominal) if db.mode == "absolute" else (None, None)


def _bound_nominal(
    binding: Any, name: str, values: Mapping[str, float], absolute: set[str],
    inputs: Mapping[str, float],
) -> float:  # fmt: skip
    """What disturbance input ``name`` receives at ``w = 0`` under ``binding``: 0 for a
    deviation input; for an absolute one the model's nominal (a parameter of that name), else
    the binding's nominal, else the input's start value (0 without one)."""
    db = binding.disturbance(name)
    if db.mode == "deviation":
        return 0.0
    if name in absolute:
        return float(values[name])
    return float(db.nominal) if db.nominal is not None else float(inputs.get(db.variable, 0.0))


def resolve_plant(config: PlantConfig | Mapping[str, Any] | None = None) -> ResolvedPlant:
    """Resolve a plant config (a :class:`PlantConfig`, its dict form, or None for the CSTR)."""
    if config is None:
        config = PlantConfig()
    elif isinstance(config, Mapping):
        from plantsim.config import from_dict

        config = from_dict(PlantConfig, dict(config))
    return ResolvedPlant(config)


def _differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        out: list[str] = []
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b or a[k] != b[k]:
                out += _differences(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    if a == b:
        return []
    return [f"{prefix.rstrip('.')}: {a!r} in the set file, {b!r} for this plant"]


def check_set_for(
    inv: Any, plant: ResolvedPlant, *, robust: bool | None, path: str = "set"
) -> None:
    """Raise :class:`~plantsim.invariance.SetMismatchError` unless ``inv`` fits ``plant``.

    The message names each difference: the kind (CIS where an RCIS is expected, or the
    reverse; ``robust=None`` accepts either), the spec (boxes, ``dt``) and every model parameter
    that differs, e.g. ``params.UA: 50000.0 in the set file, 40000.0 for this plant``.
    """
    from plantsim.invariance import SetMismatchError

    kind = "RCIS" if robust else "CIS"
    problems: list[str] = []
    if robust is not None and bool(inv.robust) != bool(robust):
        have = "an RCIS" if inv.robust else "a CIS"
        problems.append(f"it is {have}, but {'an' if robust else 'a'} {kind} is expected here")
    if inv.spec.to_dict() != plant.spec.to_dict():
        problems += [f"spec {d}" for d in _differences(inv.spec.to_dict(), plant.spec.to_dict())]
    want = plant.enclosure_model().to_dict()
    if inv.model != want:
        problems += _differences(inv.model, want)
    if problems:
        flag = " --robust" if robust or inv.robust else ""
        raise SetMismatchError(
            f"{path} does not fit plant {plant.name!r} ({plant.fmu_path.name}): "
            + "; ".join(problems)
            + f". Compute one with `plantsim sets compute{flag}"
            + f" --plant {plant.config.name}` (and the same --param/--fmu options)"
        )
