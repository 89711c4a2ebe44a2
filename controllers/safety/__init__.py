"""Safety checks: does input ``u`` at state ``x`` keep the next state in the safe set ``R``?

The Safety Supervisor's "Model" block (paper Fig. 1, Sec. 3.2 and 4.2), one seam for every
check: a pure, batch-first ``check(x, u) -> Verdict`` (safe, predicted state, margin, worst
disturbance; :mod:`~controllers.safety.base`). The checks, each registered by name
(:mod:`~controllers.safety.registry`; :func:`make_check` builds one for a plant):

* ``"nominal"`` — :class:`NominalCheck`: the paper's deterministic check ``x̂'(w = 0) ∈ R`` on a
  second FMU instance or the CasADi model (:mod:`~controllers.safety.nominal`);
* ``"closed-form"`` — :class:`ClosedFormCheck`: the paper's linearized worst case over ``W`` in
  closed form (:mod:`~controllers.safety.closed_form`), on a :class:`Linearizer`
  (:mod:`~controllers.safety.linearizers`);
* ``"milp"`` — :class:`MILPCheck`: the paper's MILP on the same linearization, Pyomo + HiGHS
  (:mod:`~controllers.safety.milp`; Pyomo is imported when such a check is made);
* ``"sound"`` — :class:`SoundCheck`: beyond the paper, the linearization remainder bounded
  soundly (:mod:`~controllers.safety.sound`, on a :class:`SensitivityModel` of
  :mod:`~controllers.safety.sensitivity`).

The paper CSTR's fast paths are C (:mod:`controllers._robust_fast`, optional: without it the
checks run their numpy code with the same decisions); their costs are measured by
``benchmarks/bench_robust.py`` and reported in ``docs/performance.md``.

Adding a check: a module that defines it and calls :func:`register_check` with its factory
``(plant, region, **options) -> SafetyCheck`` and the names of its options — imported below, or
by user code before :func:`make_check` is asked for it.

Example:
    >>> from plantsim.plant_config import resolve_plant
    >>> from plantsim.sets import Polytope
    >>> rp = resolve_plant()
    >>> check = make_check("sound", Polytope.from_box(rp.spec.X), plant=rp)
    >>> bool(check.check([0.5, 350.0], [300.0]).safe[0])
    True
"""

from controllers.safety.base import OneStepModel, SafetyCheck, Verdict, as_batch, scaled_margin
from controllers.safety.closed_form import ClosedFormCheck, affine_worst_case
from controllers.safety.linearizers import (
    LINEARIZERS,
    AffinePrediction,
    CasadiLinearizer,
    FMULinearizer,
    HybridLinearizer,
    Linearizer,
    ModelLinearizer,
    make_linearizer,
    resolve_linearizer,
)
from controllers.safety.milp import MILPCheck

# the check modules register their checks on import, in this order (available_checks())
from controllers.safety.nominal import CasadiPredictor, FMUModel, NominalCheck  # noqa: I001
from controllers.safety.registry import (
    CheckEntry,
    TimingVariant,
    available_checks,
    check_entry,
    make_check,
    register_check,
    timing_variants,
    unregister_check,
)
from controllers.safety.sensitivity import CSTRSensitivityModel, SensitivityModel
from controllers.safety.sound import AffineEnclosure, SoundCheck, affine_enclosure
from plantsim.errors import WorstCaseError

CHECKS = available_checks()
"""The checks this package registers, in order: ``nominal``, ``closed-form``, ``milp``,
``sound``."""

__all__ = [
    "CHECKS",
    "LINEARIZERS",
    "AffineEnclosure",
    "AffinePrediction",
    "CSTRSensitivityModel",
    "CasadiLinearizer",
    "CasadiPredictor",
    "CheckEntry",
    "ClosedFormCheck",
    "FMULinearizer",
    "FMUModel",
    "HybridLinearizer",
    "Linearizer",
    "MILPCheck",
    "ModelLinearizer",
    "NominalCheck",
    "OneStepModel",
    "SafetyCheck",
    "SensitivityModel",
    "SoundCheck",
    "TimingVariant",
    "Verdict",
    "WorstCaseError",
    "affine_enclosure",
    "affine_worst_case",
    "as_batch",
    "available_checks",
    "check_entry",
    "make_check",
    "make_linearizer",
    "register_check",
    "resolve_linearizer",
    "scaled_margin",
    "timing_variants",
    "unregister_check",
]
