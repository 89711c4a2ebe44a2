"""Tests of the adaptive polytope fit (``FitConfig.adaptive``) on a double integrator, whose CIS
is bounded by slanted braking curves: few facet directions cannot certify a polytope there."""

from __future__ import annotations

import pytest

from plantsim.config import ConfigError
from plantsim.invariance import CellSets, CISConfig, FitConfig, compute_cells, fit_polytope
from plantsim.plants import Parameter, PlantDefinition
from plantsim.sets import EmptySetError
from plantsim.spec import Box, PlantSpec


def _rhs(x, u, w, p, m):  # type: ignore[no-untyped-def]
    return [x[1], p.g * (u[0] + w[0])]


DOUBLE_INTEGRATOR = PlantDefinition(
    name="double_integrator",
    spec=PlantSpec(
        name="double_integrator", state_names=("s", "v"), state_units=("m", "m/min"),
        input_names=("a",), input_units=("m/min2",), disturbance_names=("d",),
        disturbance_units=("m/min2",), X=Box((-1.0, -1.0), (1.0, 1.0)), U=Box((-1.0,), (1.0,)),
        W=Box((-0.1,), (0.1,)), dt=0.1,
    ),
    parameters=(Parameter("g", 1.0, "-"),),
    rhs=_rhs,
)  # fmt: skip


@pytest.fixture(scope="module")
def cells() -> CellSets:
    cfg = CISConfig(n_cells=(48, 48), n_inputs=(11,), substeps=2, outer=False)
    return compute_cells(DOUBLE_INTEGRATOR.enclosure_model(), cfg)


def test_few_fixed_directions_fail_with_a_nominal_message(cells: CellSets) -> None:
    with pytest.raises(EmptySetError) as e:
        fit_polytope(cells, FitConfig(n_directions=8, regrow_steps=0))
    msg = str(e.value)
    assert "robust" not in msg  # a nominal set
    assert "with 8 directions" in msg and "fit.adaptive" in msg


def test_the_adaptive_fit_doubles_until_it_keeps_enough(cells: CellSets) -> None:
    res = fit_polytope(cells, FitConfig(n_directions=8, regrow_steps=0, adaptive=True))
    assert res.certificate.holds and res.fraction >= 0.5 and res.note == ""
    assert [n for n, _ in res.attempts] == [8, 16, 32][: len(res.attempts)]
    assert res.attempts[-1] == (res.n_directions, res.fraction)
    assert all(f == 0.0 for _, f in res.attempts[:-1])  # the smaller counts failed
    fixed = fit_polytope(cells, FitConfig(n_directions=res.n_directions, regrow_steps=0))
    assert fixed.polytope == res.polytope  # the same fit as that fixed count


def test_the_impossible_case_says_what_to_change(cells: CellSets) -> None:
    cfg = FitConfig(n_directions=4, regrow_steps=0, adaptive=True, max_directions=8)
    with pytest.raises(EmptySetError) as e:
        fit_polytope(cells, cfg)
    msg = str(e.value)
    assert msg.startswith("no certified control invariant polytope with 4 to 8 facet directions")
    assert "a convex polytope cannot reach it" in msg and "cis.n_cells" in msg
    assert "fit.max_directions" in msg


def test_a_share_short_of_min_retention_is_noted(cells: CellSets) -> None:
    cfg = FitConfig(
        n_directions=32, regrow_steps=0, adaptive=True, max_directions=32, min_retention=0.99
    )
    res = fit_polytope(cells, cfg)
    assert res.certificate.holds and res.fraction < 0.99 and res.attempts == ((32, res.fraction),)
    assert res.note.startswith(
        f"the certified control invariant polytope keeps {100 * res.fraction:.1f}% of the cells "
        "at best (32 directions"
    )
    assert "short of fit.min_retention = 99%" in res.note


def test_adaptive_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="min_retention"):
        FitConfig(min_retention=1.5)
    with pytest.raises(ConfigError, match="max_directions"):
        FitConfig(n_directions=64, max_directions=32, adaptive=True)


def test_the_config_hash_counts_adaptive_settings_only_when_adaptive() -> None:
    from plantsim.invariance import config_hash

    cis = CISConfig()

    def h(fit: FitConfig) -> str:
        return config_hash("m", cis, fit, {})

    assert h(FitConfig()) == h(FitConfig(min_retention=0.9, max_directions=128))
    assert h(FitConfig(adaptive=True)) != h(FitConfig())
    assert h(FitConfig(adaptive=True)) != h(FitConfig(adaptive=True, min_retention=0.9))
