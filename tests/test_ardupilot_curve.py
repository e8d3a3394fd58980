"""ArduPilot's thrust curve and frame numbering (mixers/ardupilot): known answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, strategies as st

from mixers.airframe import load_airframe, parse_airframe
from mixers.ardupilot.curve import PINNED_PARAMS, ThrustCurve
from mixers.ardupilot.frames import derive_motor_order
from mixers.errors import AirframeError


def test_pinned_linear_curve_known_points() -> None:
    # MOT_SPIN_MIN 0.15, MOT_SPIN_MAX 0.95 over 1000-2000 us: zero thrust at 1150 us,
    # full thrust at 1950 us, linear between (MOT_THST_EXPO 0).
    curve = ThrustCurve.from_params(PINNED_PARAMS)
    assert curve.pwm_from_thrust([0.0, 0.5, 1.0]) == pytest.approx([1150.0, 1550.0, 1950.0])
    assert curve.thrust_from_pwm([1000.0, 1100.0, 1150.0, 1550.0, 1950.0, 2000.0]) == pytest.approx(
        [0.0, 0.0, 0.0, 0.5, 1.0, 1.0])


def test_expo_curve_matches_ardupilot_formula() -> None:
    # ArduPilot's apply_thrust_curve_and_volt_scaling at expo 0.65, thrust 0.25, by hand.
    e, t = 0.65, 0.25
    throttle = ((e - 1) + np.sqrt((1 - e) ** 2 + 4 * e * t)) / (2 * e)
    curve = ThrustCurve(expo=e)
    assert curve.pwm_from_thrust(t) == pytest.approx(1000 + 1000 * (0.15 + 0.8 * throttle))


@given(st.floats(-1.0, 1.0), st.floats(0.0, 1.0))
def test_inverse_is_exact(expo: float, thrust: float) -> None:
    curve = ThrustCurve(expo=expo)
    assert curve.thrust_from_pwm(curve.pwm_from_thrust(thrust)) == pytest.approx(thrust, abs=1e-9)


@pytest.mark.parametrize("params", [
    {**PINNED_PARAMS, "MOT_PWM_MIN": 0.0},
    {**PINNED_PARAMS, "MOT_SPIN_MIN": 0.96},
    {**PINNED_PARAMS, "MOT_THST_EXPO": float("nan")},
])
def test_bad_parameters_are_refused(params: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="thrust curve"):
        ThrustCurve.from_params(params)


@pytest.mark.parametrize("name", ["coax_octo_paper", "coax_octo_interference"])
def test_declared_order_follows_from_geometry(name: str) -> None:
    airframe = load_airframe(name)
    assert airframe.ardupilot is not None
    frame = airframe.ardupilot
    assert derive_motor_order(airframe, frame.frame_class, frame.frame_type) == frame.motor_order
    assert frame.motor_order == (3, 5, 7, 1, 6, 4, 2, 8)


def test_order_that_is_not_a_permutation_is_refused() -> None:
    data = load_airframe().model_dump()
    data["ardupilot"]["motor_order"] = [3, 5, 7, 1, 6, 4, 2, 2]
    with pytest.raises(AirframeError, match="motor_order"):
        parse_airframe(data)


def test_numbering_does_not_change_the_table_hash() -> None:
    data = load_airframe().model_dump()
    data.pop("ardupilot")
    assert parse_airframe(data).content_hash == load_airframe().content_hash
