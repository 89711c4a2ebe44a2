"""The registry of safety checks: a new check is one module that registers it, and
``make_check`` refuses an unknown name or option, naming it."""

from __future__ import annotations

import importlib.util
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from controllers.safety import (
    CHECKS,
    SafetyCheck,
    available_checks,
    check_entry,
    make_check,
    register_check,
    timing_variants,
    unregister_check,
)
from plantsim import native
from plantsim.config import ConfigError
from plantsim.plant_config import PlantConfig, resolve_plant
from plantsim.sets import Polytope

ALWAYS_REJECT = textwrap.dedent(
    '''
    """A check that rejects every input (registered as "always-reject")."""

    import numpy as np

    from controllers.safety import Verdict, as_batch, register_check, scaled_margin


    class AlwaysReject:
        def __init__(self, region, spec, strict=True):
            self.region, self.spec, self.strict = region, spec, strict
            self.tolerance = float("inf")

        def check(self, x, u):
            xa, ua = as_batch(self.spec, x, u)
            margin = scaled_margin(self.region, self.spec, xa)
            return Verdict(np.zeros(len(xa), bool), xa.copy(), margin, np.zeros((len(xa), 2)))

        def describe(self):
            return {"kind": "always_reject", "strict": self.strict}


    def _always_reject(plant, region, strict=True):
        return AlwaysReject(region, plant.spec, strict)


    register_check("always-reject", _always_reject, options=("strict",))
    '''
)


@pytest.fixture
def plant():
    return resolve_plant()


@pytest.fixture
def region(plant) -> Polytope:
    return Polytope.from_box(plant.spec.X)


@pytest.fixture
def new_check_module(tmp_path: Path):
    """The module above, written to a file and imported; its check unregistered afterwards."""
    path = tmp_path / "always_reject.py"
    path.write_text(ALWAYS_REJECT, encoding="utf-8")
    spec = importlib.util.spec_from_file_location("always_reject", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["always_reject"] = module
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop("always_reject", None)
    unregister_check("always-reject")


def test_the_package_registers_its_checks_in_order(plant) -> None:
    assert CHECKS == ("nominal", "closed-form", "milp", "sound")
    assert available_checks()[:4] == CHECKS
    assert check_entry("closed-form").options == ("linearizer",)
    assert check_entry("milp").options == ("linearizer", "rebuild", "warm_start")
    assert check_entry("nominal").options == check_entry("sound").options == ()
    names = [name for name, _, _ in timing_variants(plant)]
    assert names == ["nominal", "closed-form", "closed-form-hybrid", "closed-form-fmu", "milp",
                     "milp-cold", "milp-rebuilt", "sound"]  # fmt: skip
    other = [name for name, _, _ in timing_variants(resolve_plant(PlantConfig("van_de_vusse")))]
    assert other == ["nominal", "closed-form", "closed-form-casadi", "milp", "milp-cold",
                     "milp-rebuilt", "sound"]  # fmt: skip


def test_a_check_in_a_new_module_is_made_by_name(new_check_module, plant, region) -> None:
    assert "always-reject" in available_checks()
    check = make_check("always-reject", region, plant=plant, strict=False)
    assert isinstance(check, new_check_module.AlwaysReject) and isinstance(check, SafetyCheck)
    assert check.describe() == {"kind": "always_reject", "strict": False}
    v = check.check([0.5, 350.0], [300.0])
    assert not v.safe.any() and v.margin[0] > 0.0
    # its default timing row: its own name, no options
    assert timing_variants(plant)[-1] == ("always-reject", "always-reject", {})
    with pytest.raises(ConfigError, match="'always-reject' is already registered"):
        register_check("always-reject", new_check_module._always_reject)


def test_an_unknown_check_is_refused_naming_the_registered_ones(plant, region) -> None:
    names = "nominal, closed-form, milp, sound"
    with pytest.raises(ConfigError, match=f"unknown check 'gurobi'; choose one of: {names}"):
        make_check("gurobi", region, plant=plant)


def test_an_option_the_check_does_not_take_is_refused_naming_it(plant, region) -> None:
    with pytest.raises(
        ConfigError, match="'sound' takes no option 'linearizer'; its options: none"
    ):
        make_check("sound", region, plant=plant, linearizer="fmu")
    with pytest.raises(ConfigError, match=r"takes no option 'rebuild'; its options: linearizer"):
        make_check("closed-form", region, plant=plant, rebuild=True)
    with pytest.raises(ConfigError, match="unknown linearizer 'finite'"):
        make_check("closed-form", region, plant=plant, linearizer="finite")


def test_a_timing_row_may_only_pass_the_checks_options() -> None:
    from controllers.safety import TimingVariant

    with pytest.raises(ConfigError, match="passes option.s. fast the check does not take"):
        register_check(
            "never-registered", lambda plant, region: None,
            timing=(TimingVariant("never-registered-fast", {"fast": True}),),
        )  # fmt: skip
    assert "never-registered" not in available_checks()


@pytest.mark.skipif(
    native.optional("controllers._robust_fast") is None,
    reason="controllers._robust_fast is not built (or hidden by PLANTSIM_NATIVE_DISABLE)",
)
def test_make_check_equals_the_classes_it_builds(plant, region) -> None:
    from controllers.safety import ClosedFormCheck, ModelLinearizer

    made = make_check("closed-form", region, plant=plant)
    direct = ClosedFormCheck(ModelLinearizer(plant.spec), region)
    x, u = np.array([[0.5, 350.0], [0.6, 351.0]]), np.array([[300.0], [305.0]])
    a, b = made.check(x, u), direct.check(x, u)
    assert np.array_equal(a.margin, b.margin) and np.array_equal(a.w_worst, b.w_worst)
