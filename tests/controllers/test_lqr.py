"""The saturated LQR: designed on the model's one-step map, stabilizing on the FMU plant."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.base import Controller
from controllers.lqr import LQRConfig, LQRController
from plantsim.config import ConfigError, from_dict
from plantsim.fmu_plant import cstr_plant
from plantsim.model import cstr_model
from plantsim.spec import SpecError


@pytest.fixture(scope="module")
def model():
    return cstr_model()


def test_gain_places_the_discrete_poles_inside_the_unit_circle(model) -> None:
    lqr = LQRController(model)
    assert isinstance(lqr, Controller)
    Ad, Bd, _ = model.jacobians(lqr.x_s, lqr.u_s)
    # The open loop is unstable at this steady state (an eigenvalue outside the unit circle) ...
    assert np.abs(np.linalg.eigvals(Ad)).max() > 1.0
    # ... and the closed loop is stable.
    poles = np.linalg.eigvals(Ad - Bd @ lqr.K)
    assert np.abs(poles).max() < 1.0
    np.testing.assert_allclose(np.sort(np.abs(poles)), np.sort(np.abs(lqr.closed_loop_poles)))


def test_operating_point_is_a_steady_state_of_the_plant(model) -> None:
    lqr = LQRController(model, LQRConfig(operating_point=(("T", 352.0),)))
    assert lqr.x_s[1] == pytest.approx(352.0)
    plant = cstr_plant(x0=lqr.x_s)
    np.testing.assert_allclose(plant.step(lqr.u_s), lqr.x_s, atol=1e-8)


def test_saturates_to_U(model) -> None:
    lqr = LQRController(model)
    assert lqr.act([0.05, 345.0])[0] == 315.0  # cold, little A: heat as hard as allowed
    assert lqr.act([0.95, 355.0])[0] == 285.0  # hot, much A: cool as hard as allowed


def test_regulates_the_fmu_plant_to_the_operating_point(model) -> None:
    lqr = LQRController(model)
    plant = cstr_plant()
    for x0 in ([0.3, 354.0], [0.7, 345.5], [0.25, 349.0]):
        x = plant.reset(x0)
        for _ in range(60):
            x = plant.step(lqr.act(x))
        np.testing.assert_allclose(x, lqr.x_s, atol=1e-3)


def test_bad_configuration_and_state(model) -> None:
    with pytest.raises(ConfigError, match="state_scale needs 2 values"):
        LQRController(model, LQRConfig(state_scale=(1.0,)))
    with pytest.raises(ConfigError, match="positive finite"):
        LQRConfig(input_scale=(0.0,))
    with pytest.raises(ConfigError, match="unknown setting 'gain'"):
        from_dict(LQRConfig, {"gain": 3})
    with pytest.raises(ConfigError, match="outside U"):
        LQRController(model, LQRConfig(operating_point=(("T", 300.0),)))
    with pytest.raises(SpecError, match="not finite"):
        LQRController(model).act([np.nan, 350.0])
