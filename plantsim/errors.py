"""Every error the toolkit raises on purpose, in one module.

Each is a :class:`PlantsimError` — bad input, a corrupt file, a failed FMU, a model that cannot
be evaluated, a solver that found nothing — so one ``except PlantsimError`` tells them apart from
bugs (the ``plantsim`` command prints such an error as one line and exits with status 2). Each
also has the builtin base its kind of failure calls for, so ``except ValueError`` /
``except RuntimeError`` / ``except FileNotFoundError`` catch them too:

* ``ValueError``: a value or a file that is not what is allowed — :class:`SpecError` (with
  :class:`OutsideBoxError`, :class:`OutsideSetError`), :class:`ConfigError` (with
  :class:`ObjectiveError`), :class:`CorruptFileError` (with :class:`SetCertificateError`),
  :class:`PolytopeError` (with :class:`EmptySetError`), :class:`SetMismatchError`,
  :class:`BindingError`, :class:`PlantError`, :class:`IntervalError`, :class:`TaskStateError`,
  :class:`CodegenError`, :class:`FMUMismatchError`;
* ``FileNotFoundError``: :class:`MissingFileError`;
* ``RuntimeError``: a computation that failed — :class:`FMUError`, :class:`ModelError`,
  :class:`ModelEvaluationError`, :class:`SteadyStateError`, :class:`ReferenceSolverError`,
  :class:`WorstCaseError`, :class:`MPCError`, :class:`GeneratedCodeError`,
  :class:`FolderLockedError`.

The modules that raise them import them from here (``plantsim.config.ConfigError`` and the like
are these classes). This module imports nothing of the toolkit, so any module can import it.

Example:
    >>> from plantsim.config import ConfigError
    >>> issubclass(ConfigError, PlantsimError) and issubclass(ConfigError, ValueError)
    True
    >>> ConfigError is __import__("plantsim.errors").errors.ConfigError
    True
"""

from __future__ import annotations

__all__ = [
    "PlantsimError",
    "BindingError",
    "CodegenError",
    "ConfigError",
    "CorruptFileError",
    "EmptySetError",
    "FMUError",
    "FMUMismatchError",
    "FolderLockedError",
    "GeneratedCodeError",
    "IntervalError",
    "MPCError",
    "MissingFileError",
    "ModelError",
    "ModelEvaluationError",
    "ObjectiveError",
    "OutsideBoxError",
    "OutsideSetError",
    "PlantError",
    "PolytopeError",
    "ReferenceSolverError",
    "SetCertificateError",
    "SetMismatchError",
    "SpecError",
    "SteadyStateError",
    "TaskStateError",
    "WorstCaseError",
]


class PlantsimError(Exception):
    """Base class of every error the toolkit raises on purpose; the message names the bad value
    (or file) and what is allowed."""


class SpecError(PlantsimError, ValueError):
    """A value does not fit the plant specification (wrong shape, non-finite, out of range).

    Raised by ``plantsim.spec``.
    """


class ConfigError(PlantsimError, ValueError):
    """A configuration value or key is not valid; the message names it and what is allowed.

    Raised by ``plantsim.config``.
    """


class CorruptFileError(PlantsimError, ValueError):
    """A result file exists but cannot be parsed (truncated, corrupt, or not what was expected).

    Raised by ``plantsim.io``.
    """


class MissingFileError(PlantsimError, FileNotFoundError):
    """An input file does not exist; the message names every absolute path that was tried.

    Raised by ``plantsim.io``.
    """


class OutsideBoxError(SpecError):
    """A state given to ``reset`` is outside ``X``, an input outside ``U`` or a disturbance
    outside ``W`` (and the plant or the call did not pass ``allow_outside=True``). A
    :class:`~plantsim.spec.SpecError`, so a ``ValueError``.

    Raised by ``plantsim.plant``.
    """


class OutsideSetError(SpecError):
    """A state for which a certified input was asked is not in a cell of the backup table: it is
    outside ``R`` (no certificate covers it). A :class:`SpecError` (and so a ``ValueError``).

    Raised by ``plantsim.invariance.backup``.
    """


class ObjectiveError(ConfigError):
    """An objective is mis-specified or breaks ``min r1 > r2`` over the reward set.

    Raised by ``plantsim.rewards``.
    """


class SetCertificateError(CorruptFileError):
    """A set file's certificate does not hold when re-run: a facet leaves ``X``, a cell meeting
    ``R`` has no table input, or a cell's table input does not keep its successors in ``R``. A
    :class:`~plantsim.io.CorruptFileError` (and so a ``ValueError``).

    Raised by ``plantsim.invariance.verify``.
    """


class PolytopeError(PlantsimError, ValueError):
    """A polytope is malformed (shapes, non-finite entries) or an operation does not apply to it.

    Raised by ``plantsim.sets``.
    """


class EmptySetError(PolytopeError):
    """The operation needs a non-empty polytope (or one with volume) and got an empty one.

    Raised by ``plantsim.sets``.
    """


class SetMismatchError(PlantsimError, ValueError):
    """A set file belongs to another plant, parameter set, sampling time, disturbance or config.

    Raised by ``plantsim.invariance.files``.
    """


class BindingError(PlantsimError, ValueError):
    """A binding is malformed, or does not fit the spec it is used with.

    Raised by ``plantsim.binding``.
    """


class PlantError(PlantsimError, ValueError):
    """A plant definition is malformed, or a name (plant, parameter) is unknown.

    Raised by ``plantsim.plants.base`` and ``plantsim.plants.derived``.
    """


class IntervalError(PlantsimError, ValueError):
    """The expression graph cannot be evaluated in interval arithmetic (unsupported operation,
    not an SX function) or the input boxes are malformed.

    Raised by ``plantsim.plants.intervals``.
    """


class TaskStateError(PlantsimError, ValueError):
    """A saved task state is malformed, foreign or not what the task expects (it is ignored).

    Raised by ``plantsim.sweep``.
    """


class CodegenError(PlantsimError, ValueError):
    """A plant definition cannot be turned into an FMU (bad name, size or value); says which.

    Raised by ``plantsim.fmu_codegen`` and ``plantsim.fmu_build``.
    """


class FMUMismatchError(PlantsimError, ValueError):
    """The FMU does not play the plant it is named for: a variable is missing or of the wrong
    causality, a parameter's unit differs, or its steps disagree with the definition's model
    (the message names what differs).

    Raised by ``plantsim.fmu_check``.
    """


class FMUError(PlantsimError, RuntimeError):
    """The FMU could not be loaded, or an FMI call did not return fmi2OK/fmi2Warning.

    Raised by ``plantsim.fmi``, ``plantsim.fmu_base``, ``plantsim.fmu_plant``,
    ``plantsim.fmu_batch`` and ``plantsim.binding``.
    """


class ModelError(PlantsimError, RuntimeError):
    """The model could not be evaluated (integrator failure, steady state not found).

    Raised by ``plantsim.model``.
    """


class ModelEvaluationError(PlantsimError, RuntimeError):
    """The model returned non-finite values where it must be defined (inside the state box).

    Raised by ``plantsim.invariance.models``.
    """


class SteadyStateError(PlantsimError, RuntimeError):
    """No feasible steady state was found (e.g. the set contains none).

    Raised by ``plantsim.economics``.
    """


class ReferenceSolverError(PlantsimError, RuntimeError):
    """The reference integrator did not reach the end of the step.

    Raised by ``plantsim.reference``.
    """


class WorstCaseError(PlantsimError, RuntimeError):
    """The worst-case problem could not be solved (solver status not optimal).

    Raised by ``controllers.safety``.
    """


class MPCError(PlantsimError, RuntimeError):
    """The MPC found no input: IPOPT failed and no fallback was usable (the message says why).

    Raised by ``controllers.mpc``.
    """


class GeneratedCodeError(PlantsimError, RuntimeError):
    """The generated C code of a model is unavailable: no compiler, compiling or loading failed,
    the model is not a derived one, or it was hidden by ``PLANTSIM_NATIVE_DISABLE``.

    Raised by ``controllers.sound_codegen``.
    """


class FolderLockedError(PlantsimError, RuntimeError):
    """Another process holds the study folder's lock (the message names it).

    Raised by ``studies.lock``.
    """
