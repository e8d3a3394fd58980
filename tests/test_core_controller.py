"""Flight controller: hover equilibrium, signs of the corrections, yaw independence, phases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from mixers.airframe import load_airframe
from ftc_service.control.controller import FlightController, FlightPlan, euler_to_rotation

AF = load_airframe("coax_octo_paper")
ZERO = np.zeros(3)


def hovering(plan=None):
    c = FlightController(AF, plan=plan or FlightPlan(takeoff_s=0.0, altitude_m=1.0, land_s=100.0))
    c.update_phase(0.0, np.array([0.0, 0.0, 0.0]), ZERO, 0.0)
    c.phase = "hover"
    c.altitude_ref_m = 1.0
    return c


def wrench(c, roll=0.0, pitch=0.0, yaw=0.0, rates=(0.0, 0.0, 0.0), pos=(0.0, 0.0, -1.0), mode="full"):
    return c.compute(0.005, roll, pitch, yaw, *rates, np.array(pos), ZERO, mode, 0.0)


def test_hover_at_the_reference_asks_for_the_hover_wrench():
    v = wrench(hovering())
    assert v[0] == pytest.approx(AF.weight_n, rel=1e-9)
    assert np.allclose(v[1:], 0.0, atol=1e-12)


def test_attitude_and_position_corrections_have_the_right_signs():
    c = hovering()
    assert wrench(c, roll=0.1)[1] < 0            # rolled right: roll back left
    assert wrench(c, pitch=0.1)[2] < 0           # nose up: pitch down
    assert wrench(c, yaw=-0.2)[3] > 0            # turned left of the heading: yaw right
    assert wrench(c, rates=(0.5, 0.0, 0.0))[1] < 0   # damping
    assert wrench(c, pos=(1.0, 0.0, -1.0))[2] > 0    # north of the hold point: nose up to go south
    assert wrench(c, pos=(0.0, 1.0, -1.0))[1] < 0    # east: roll left to go west
    assert wrench(c, pos=(0.0, 0.0, -0.8))[0] > AF.weight_n   # low: more thrust


@settings(max_examples=40)
@given(st.floats(-math.pi, math.pi), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_tilt_control_does_not_depend_on_yaw_in_yaw_sacrificed_mode(yaw, dx, dy):
    """The torque asked for, seen in the world frame, is the same at every heading."""
    c = hovering()
    ref = wrench(c, yaw=0.0, pos=(dx, dy, -1.0), mode="yaw_sacrificed")
    c = hovering()
    v = wrench(c, yaw=yaw, pos=(dx, dy, -1.0), mode="yaw_sacrificed")
    R = np.array(euler_to_rotation(0.0, 0.0, yaw)).reshape(3, 3)
    assert np.allclose(R[:2, :2] @ np.array(v[1:3]), np.array(ref[1:3]), atol=1e-9)
    assert v[0] == pytest.approx(ref[0])
    assert v[3] == pytest.approx(0.0, abs=1e-12)   # yaw: only rate damping, no heading hold


def test_integrators_restore_across_a_switch():
    c = hovering()
    for _ in range(400):
        wrench(c, pos=(0.3, -0.2, -0.9))
    snap = c.snapshot()
    assert all(abs(x) > 0 for x in snap)
    for _ in range(100):
        wrench(c, pos=(-0.5, 0.5, -1.2))
    c.restore(snap)
    assert c.snapshot() == snap


def test_phases_follow_the_plan():
    c = FlightController(AF, plan=FlightPlan(takeoff_s=1.0, altitude_m=1.0, land_s=5.0))
    c.update_phase(0.5, ZERO, ZERO, 0.3)
    assert c.phase == "ground" and not c.motors_on
    c.update_phase(1.0, ZERO, ZERO, 0.3)
    assert c.phase == "takeoff" and c.yaw_ref_rad == 0.3
    t = 1.0
    while t < 4.0:      # climb with the vehicle following the reference exactly
        t += 0.005
        c.update_phase(t, np.array([0.0, 0.0, -c.altitude_ref_m]), ZERO, 0.3)
    assert c.phase == "hover"
    c.update_phase(5.0, np.array([0.0, 0.0, -1.0]), ZERO, 0.3)
    assert c.phase == "landing"
    t = 5.0
    while t < 9.0 and c.phase != "landed":
        t += 0.005
        c.update_phase(t, np.array([0.0, 0.0, -max(0.0, c.altitude_ref_m)]), ZERO, 0.3)
    assert c.phase == "landed" and not c.motors_on


def test_flight_plan_is_validated():
    with pytest.raises(ValidationError):
        FlightPlan(takeoff_s=10.0, altitude_m=1.0, land_s=5.0)
    with pytest.raises(ValidationError):
        FlightPlan(takeoff_s=1.0, altitude_m=1.0, land_s=5.0, speed=3)
