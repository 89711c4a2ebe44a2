"""Tests of plantsim.economics: the economic steady state of paper eq. (ss_opt)."""

from __future__ import annotations

import numpy as np
import pytest

from plantsim.cstr import CSTR_SPEC, CSTRParameters, cstr_rhs
from plantsim.economics import (
    SteadyStateError,
    cstr_economic_steady_state,
    cstr_steady_state_curve,
)
from plantsim.sets import Polytope
from plantsim.spec import Box

PAPER_X = np.array([0.41, 354.98])
PAPER_U = 298.68


def test_steady_state_curve_is_steady() -> None:
    T = np.linspace(345.0, 355.0, 11)
    cA, Tc = cstr_steady_state_curve(T)
    res = cstr_rhs(np.column_stack([cA, T]), Tc[:, None])
    assert np.max(np.abs(res)) < 1e-9


def test_optimum_over_x_matches_the_paper() -> None:
    # the paper's CIS spans the whole temperature range, so the optimum sits at T = 355 K
    ss = cstr_economic_steady_state(Polytope.from_box(CSTR_SPEC.X))
    assert abs(ss.x[0] - PAPER_X[0]) <= 0.01
    assert abs(ss.x[1] - PAPER_X[1]) <= 0.1
    assert abs(ss.u[0] - PAPER_U) <= 0.1
    assert ss.residual < 1e-8 and ss.max_violation <= 1e-9
    assert ss.objective == pytest.approx(100 * (1 - ss.x[0]) * CSTRParameters().V)


def test_optimum_respects_the_polytope() -> None:
    # cut the hot corner off: the optimum moves to the cut, still a steady state
    P = Polytope.from_box(CSTR_SPEC.X).intersect(Box((0.0, 345.0), (1.0, 352.0)))
    ss = cstr_economic_steady_state(P)
    assert ss.x[1] == pytest.approx(352.0, abs=1e-6)
    cA, Tc = cstr_steady_state_curve(ss.x[1])
    assert ss.x[0] == pytest.approx(float(cA), abs=1e-8)
    assert ss.u[0] == pytest.approx(float(Tc), abs=1e-6)


def test_no_steady_state_in_the_set_is_an_error() -> None:
    # a thin box at high c_A and high T holds no steady state with T_c in U
    P = Polytope.from_box(Box((0.9, 354.0), (1.0, 355.0)))
    with pytest.raises(SteadyStateError, match="no feasible steady state"):
        cstr_economic_steady_state(P)
