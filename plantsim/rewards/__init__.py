"""The ``r1`` rewards: control objectives as the pluggable ``r1`` (paper Sec. 3.3 and Sec. 6.4).

The reward of paper eq. (9) is ``r = r1`` when the prediction ``x̂'`` stays in the reward set
``R`` and ``r = r2`` otherwise. Here ``r1`` carries the control objective; every objective is a
frozen dataclass implementing :class:`plantsim.transitions.StageReward` (batch-first, physical
units):

- ``regular``: ``r1 = 10,000`` (paper eq. 28) — :class:`Regular`;
- ``set-point``: ``r1 = -w ‖(x' - x_s) / s‖_p^q`` (Sec. 3.3) — :class:`SetPoint`;
- ``economic``: ``r1 = l_e(x', u)``, by default ``100 (1 - c_A') V`` (eq. reward_eco_stoc) —
  :class:`Economic`;
- ``zone``: ``r1 = -w min_{x_z ∈ X_z} ‖(x' - x_z) / s‖_p^q`` (Sec. 3.3), ``X_z`` a box
  (:class:`Zone`) or a 2-D polygon (:class:`PolytopeZone`);
- ``economic-zone``: ``r1 = l_e(x', u) + l_z(x')`` with the paper's ``l_z`` (eqs.
  reward_ecozone_stoc, reward_zone_stoc) — :class:`EconomicZone`.

All values are in score units per step (the paper's reward units).

**Which state r1 evaluates.** Every objective here scores the state the step *produces*,
``x' = x̂_{k+1}``, together with the input ``u_k`` that produced it: ``r1(x_k, u_k, x_{k+1}) =
l(x_{k+1}, u_k)``. The paper writes ``l_e(x)`` without an index; we take ``x_{k+1}`` because

* it is the state whose membership of ``R`` decides between ``r1`` and ``r2`` (one state, one
  verdict: a step is never rewarded for where it started while being judged by where it ends);
* ``l(x_k)`` does not depend on the action ``u_k`` at all, so it would carry no credit for it;
* summed over an episode it is exactly the paper's metric ``L_e = Σ_{k=1}^{200} l_e(x_k)``
  (Sec. 6.4, k from 1: the states after the inputs), and the economic MPC
  (:mod:`controllers.mpc`) maximises the same sum over its horizon.

**Scaled or physical distances.** The states have different units (mol/L and K), so a physical
Euclidean distance counts 1 K like 1 mol/L — 10% of the temperature range like 100% of the
concentration range. Set-point and zone distances are therefore taken, by default, in *fractions
of each state's range in X*: ``d_i = (x_i - x_s,i) / s_i`` with ``s = X.high - X.low``; ``scale``
overrides ``s`` (``scale = (1, 1)`` gives physical units). The paper's zone penalty ``l_z`` is
defined in K (its weight 300 is per K²), so :class:`EconomicZone` uses ``s = 1`` by default.

**The paper's requirement** ``min r1 > r2`` over ``R`` (Sec. 3.3) is checked by
:func:`check_objective`, which raises :class:`ObjectiveError` saying by how much it fails;
:func:`suggest_r2` proposes an ``r2`` for an objective that breaks it. Every objective built in
here is concave in ``x'`` and independent of ``x`` (and, for the default ``l_e``, of ``u``), so
its minimum over a polytope is attained at a vertex (the maximum of a convex function over a
polytope is at a vertex): the check is then exact (:attr:`Regular.vertex_minimum`).

**Selecting by name.** :func:`make_objective` (or :class:`ObjectiveConfig`, for study configs)
builds an objective from a name and JSON-ready parameters; unknown names and parameters are errors
listing the valid ones. Each objective also has ``symbolic(x, u, x_next)``, the same ``r1`` on
CasADi symbols (column vectors), used by :mod:`controllers.mpc`.

Example:
    >>> import numpy as np
    >>> eco = make_objective("economic")
    >>> float(eco(np.zeros((1, 2)), np.full((1, 1), 300.0), np.array([[0.4, 350.0]]))[0])
    6000.0
    >>> ez = make_objective("economic-zone")
    >>> float(ez(np.zeros((1, 2)), np.full((1, 1), 300.0), np.array([[0.4, 354.0]]))[0])
    4800.0
    >>> try:
    ...     make_objective("eco")
    ... except ObjectiveError as e:
    ...     print(e)
    unknown objective 'eco'; valid objectives: regular, set-point, economic, zone, economic-zone
"""

from __future__ import annotations

from plantsim.errors import ObjectiveError
from plantsim.rewards.checks import DEFAULT_R2_MARGIN, ObjectiveCheck, check_objective, suggest_r2
from plantsim.rewards.factory import (
    OBJECTIVES,
    ObjectiveConfig,
    make_objective,
    objective_parameters,
)
from plantsim.rewards.objectives import (
    CSTREconomic,
    Economic,
    EconomicZone,
    PolytopeZone,
    Regular,
    SetPoint,
    Zone,
    paper_zone_penalty,
)

__all__ = [
    "DEFAULT_R2_MARGIN",
    "OBJECTIVES",
    "CSTREconomic",
    "Economic",
    "EconomicZone",
    "ObjectiveCheck",
    "ObjectiveConfig",
    "ObjectiveError",
    "PolytopeZone",
    "Regular",
    "SetPoint",
    "Zone",
    "check_objective",
    "make_objective",
    "objective_parameters",
    "paper_zone_penalty",
    "suggest_r2",
]
