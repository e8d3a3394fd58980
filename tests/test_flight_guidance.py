"""Guidance: the straight leg's reference, velocity slews, reach detection and the scripted plan."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pydantic import ValidationError

from mixers.airframe import load_airframe
from ftc_service.control.controller import ControllerConfig, FlightController, FlightPlan, Waypoint
from ftc_service.errors import GuidanceError
from ftc_service.control.guidance import GuidanceMode, StraightLeg, leg_speed, slew, trapezoid, trapezoid_duration

AF = load_airframe("coax_octo_paper")
DT = 0.005


def test_trapezoid_known_answers():
    # 30 m at 3 m/s, 1.5 m/s^2: 2 s to speed (3 m), 8 s cruise (24 m), 2 s to stop
    assert trapezoid_duration(30.0, 3.0, 1.5) == pytest.approx(12.0)
    assert trapezoid(30.0, 3.0, 1.5, 1.0) == pytest.approx((0.75, 1.5, 1.5))
    assert trapezoid(30.0, 3.0, 1.5, 6.0) == pytest.approx((15.0, 3.0, 0.0))
    assert trapezoid(30.0, 3.0, 1.5, 11.0) == pytest.approx((29.25, 1.5, -1.5))
    assert trapezoid(30.0, 3.0, 1.5, 13.0) == (30.0, 0.0, 0.0)
    assert trapezoid(30.0, 3.0, 1.5, -1.0) == (0.0, 0.0, 0.0)
    # too short to reach the cruise speed: a triangle, peak sqrt(L a) = 1 m/s at half way
    assert trapezoid_duration(1.0, 3.0, 1.0) == pytest.approx(2.0)
    assert trapezoid(1.0, 3.0, 1.0, 0.5) == pytest.approx((0.125, 0.5, 1.0))
    assert trapezoid(1.0, 3.0, 1.0, 1.5) == pytest.approx((0.875, 0.5, -1.0))


def test_straight_leg_follows_its_line():
    leg = StraightLeg((0.0, 0.0, 10.0), (30.0, 40.0, 10.0), 5.0, 1.0)   # 50 m, 5 s to speed
    ref = leg.sample(8.0)        # 12.5 m in the acceleration + 15 m cruise
    assert ref.pos_m == pytest.approx((0.6 * 27.5, 0.8 * 27.5, 10.0))
    assert ref.vel_m_s == pytest.approx((3.0, 4.0, 0.0))
    assert ref.acc_m_s2 == pytest.approx((0.0, 0.0, 0.0))
    assert leg.sample(leg.duration_s + 1.0).pos_m == (30.0, 40.0, 10.0)
    # a climb faster than the vertical limit is slowed down along the line
    assert leg_speed((0, 0, 0), (0, 0, 20), 5.0, 2.0, 1.5) == pytest.approx(2.0)
    assert leg_speed((0, 0, 20), (0, 0, 0), 5.0, 2.0, 1.5) == pytest.approx(1.5)
    assert leg_speed((0, 0, 0), (30, 0, 0), 5.0, 2.0, 1.5) == 5.0


def test_slew_bounds_the_acceleration():
    v, a = slew((0.0, 0.0, 0.0), (3.0, 4.0, 0.0), 1.0, 0.5)
    assert v == pytest.approx((0.3, 0.4, 0.0)) and a == pytest.approx((0.6, 0.8, 0.0))
    v, a = slew((2.99, 4.0, 0.0), (3.0, 4.0, 0.0), 1.0, 0.5)
    assert v == (3.0, 4.0, 0.0)


def fly(c: FlightController, t0: float, t1: float, until=None) -> float:
    """Advance the controller with a vehicle that follows the reference exactly; return the time."""
    t = t0
    while t < t1 - 1e-9:
        t += DT
        ref = c.reference
        o = c.origin_ned_m or (0.0, 0.0, 0.0)
        pos = np.array([o[0] + ref.pos_m[0], o[1] + ref.pos_m[1], o[2] - ref.pos_m[2]])
        vel = np.array([ref.vel_m_s[0], ref.vel_m_s[1], -ref.vel_m_s[2]])
        c.update_phase(t, pos, vel, 0.0)
        if until is not None and until(c):
            break
    return t


def airborne(alt: float = 10.0) -> tuple[FlightController, float]:
    c = FlightController(AF, plan=None)
    c.set_plan(None)
    c.takeoff(0.0, alt)
    c.update_phase(0.0, np.array([5.0, -2.0, 0.0]), np.zeros(3), 0.0)
    t = fly(c, 0.0, 60.0, until=lambda c: c.target_reached)
    assert c.phase == "hover" and c.guidance is GuidanceMode.HOLD
    return c, t


def test_without_a_plan_the_vehicle_waits_for_a_take_off():
    c = FlightController(AF)
    c.set_plan(None)
    assert fly(c, 0.0, 100.0, until=lambda c: c.phase != "ground") == pytest.approx(100.0)
    assert not c.motors_on and c.target_reached
    with pytest.raises(GuidanceError):
        c.goto(100.0, 10.0, 0.0, 5.0, 3.0)
    c, t = airborne(10.0)
    assert c.origin_ned_m == (5.0, -2.0, 0.0)     # the take-off point is the plan frame's origin
    assert c.altitude_ref_m == pytest.approx(10.0)
    # 0.5 m/s below 3 m, 2 m/s from 6 m: about 6 + 2 + 2 + blend s, far below 20 s at 0.5 m/s
    assert t < 13.0
    with pytest.raises(GuidanceError):
        c.takeoff(t, 5.0)


def test_goto_flies_the_leg_and_reports_reaching_it():
    c, t = airborne(10.0)
    c.goto(t, 30.0, 0.0, 10.0, 3.0)
    leg_s = trapezoid_duration(30.0, 3.0, ControllerConfig().guidance_accel_m_s2)
    t1 = fly(c, t, t + 6.0)
    s, v, _ = trapezoid(30.0, 3.0, 1.5, 6.0 - DT)   # the leg starts at the first update after the command
    assert c.ref_ne_m[0] == pytest.approx(s, abs=0.02) and c.ref_vel_ne_m_s[0] == pytest.approx(v, abs=0.01)
    assert not c.target_reached
    t2 = fly(c, t1, t + 60.0, until=lambda c: c.target_reached)
    assert t2 - t == pytest.approx(leg_s, abs=0.02)
    assert c.ref_ne_m == pytest.approx([30.0, 0.0])
    # the vehicle itself far off: not reached
    c.update_phase(t2 + DT, np.array([5.0 + 29.0, -2.0, -10.0]), np.zeros(3), 0.0)
    assert not c.target_reached


def test_a_new_goto_while_moving_stops_first_without_a_velocity_step():
    c, t = airborne(10.0)
    c.goto(t, 30.0, 0.0, 10.0, 4.0)
    t = fly(c, t, t + 5.0)
    v0 = c.ref_vel_ne_m_s[0]
    c.goto(t, 0.0, 20.0, 12.0, 3.0)
    speeds = []
    t = fly(c, t, t + 40.0, until=lambda c: speeds.append(tuple(c.ref_vel_ne_m_s)) or c.target_reached)
    assert abs(speeds[0][0] - v0) <= 1.5 * DT + 1e-9           # decelerates from where it was
    steps = [math.dist(a, b) for a, b in zip(speeds, speeds[1:])]
    assert max(steps) <= 1.5 * DT + 1e-9                       # never more than a_max dt per step
    assert c.target_reached and c.ref_ne_m == pytest.approx([0.0, 20.0]) and c.altitude_ref_m == pytest.approx(12.0)


def test_velocity_then_hold_then_land():
    c, t = airborne(10.0)
    c.velocity(t, 2.0, 0.0, -1.0)    # north and up
    t = fly(c, t, t + 1.0)
    assert c.ref_vel_ne_m_s[0] == pytest.approx(2.0 / math.sqrt(5) * 1.5, abs=0.01)
    t = fly(c, t, t + 5.0)
    assert c.target_reached and c.altitude_rate_ref_m_s == pytest.approx(1.0)
    c.hold(t)
    t = fly(c, t, t + 10.0, until=lambda c: c.target_reached)
    assert c.reference.vel_m_s == (0.0, 0.0, 0.0)
    c.land(t)
    assert c.phase == "landing" and not c.target_reached
    t = fly(c, t, t + 60.0, until=lambda c: c.phase == "landed")
    assert c.phase == "landed" and c.target_reached and not c.motors_on
    with pytest.raises(GuidanceError):
        c.velocity(t, float("nan"), 0.0, 0.0)
    with pytest.raises(GuidanceError):
        c.hold(t)


def test_a_forced_descent_accepts_no_other_command():
    c, t = airborne(10.0)
    c.start_landing(t, 10.0, 0.6)
    for cmd in (lambda: c.goto(t, 1, 1, 5, 2), lambda: c.velocity(t, 1, 0, 0), lambda: c.hold(t),
                lambda: c.takeoff(t, 3)):
        with pytest.raises(GuidanceError):
            cmd()
    c.land(t)
    assert c.forced_descent and c.altitude_rate_ref_m_s == 0.0
    fly(c, t, t + 2.0)
    assert c.altitude_rate_ref_m_s == pytest.approx(-0.6)   # constant: no fast profile


def test_commands_out_of_range_are_refused():
    c, t = airborne(5.0)
    for cmd in (lambda: c.goto(t, 0, 0, 60.0, 3.0), lambda: c.goto(t, 0, 0, 10, 6.0),
                lambda: c.goto(t, 0, 0, 0.0, 3.0), lambda: c.velocity(t, 4.0, 4.0, 0.0),
                lambda: c.velocity(t, 0.0, 0.0, 3.0)):
        with pytest.raises(GuidanceError):
            cmd()
    assert c.guidance is GuidanceMode.HOLD


def test_the_scripted_plan_flies_its_waypoints_then_lands():
    wps = (Waypoint(north_m=20.0, alt_m=10.0, speed_m_s=4.0, hold_s=2.0),
           Waypoint(north_m=20.0, east_m=10.0, alt_m=15.0))
    c = FlightController(AF, plan=FlightPlan(takeoff_s=1.0, altitude_m=10.0, waypoints=wps))
    assert c.plan.land_s is None
    seen = []
    fly(c, 0.0, 200.0, until=lambda c: seen.append((c.guidance, tuple(c.ref_ne_m), c.altitude_ref_m))
        or c.phase == "landed")
    modes = [g for g, *_ in seen]
    order = [g for i, g in enumerate(modes) if i == 0 or modes[i - 1] is not g]
    assert order == [GuidanceMode.IDLE, GuidanceMode.TAKEOFF, GuidanceMode.HOLD, GuidanceMode.GOTO,
                     GuidanceMode.LAND]
    at_first = [ne == (20.0, 0.0) for _, ne, _ in seen]
    assert 2.0 <= sum(at_first) * DT < 2.0 + 0.5     # its hold_s, then the next leg
    assert max(ne[0] for _, ne, _ in seen) == pytest.approx(20.0)
    assert max(a for *_, a in seen) == pytest.approx(15.0)
    assert c.phase == "landed" and c.ref_ne_m == pytest.approx([20.0, 10.0])


def test_plan_validation():
    assert FlightPlan().land_s == 68.0                      # no waypoints: the paper's landing time
    with pytest.raises(ValidationError):
        FlightPlan(takeoff_s=1.0, altitude_m=60.0, land_s=50.0)
    with pytest.raises(ValidationError):
        Waypoint(north_m=1.0, alt_m=10.0, speed_m_s=6.0)
    with pytest.raises(ValidationError):
        FlightPlan(waypoints=[{"north_m": 1.0}])            # alt_m is required


def test_a_restarted_controller_flies_on_to_the_leg_s_target():
    """The journal's guidance state: a controller restored mid-leg finishes the leg and the plan."""
    wps = [Waypoint(north_m=30.0, alt_m=10.0), Waypoint(north_m=30.0, east_m=20.0, alt_m=10.0)]
    plan = FlightPlan(takeoff_s=1.0, altitude_m=10.0, waypoints=wps)
    c = FlightController(AF, plan=plan)
    t = fly(c, 0.0, 200.0, until=lambda c: c.guidance is GuidanceMode.GOTO and c.ref_ne_m[0] > 15.0)
    state = json.loads(json.dumps(c.guidance_state()))       # through the journal's JSON
    d = FlightController(AF, plan=plan)
    d.phase, d.origin_ned_m, d.altitude_ref_m, d._t_phase = c.phase, c.origin_ned_m, c.altitude_ref_m, t
    d.restore_guidance(state, t)
    assert d.guidance is GuidanceMode.GOTO and d.plan_progress == c.plan_progress
    seen = []
    fly(d, t, t + 120.0, until=lambda d: seen.append(tuple(d.ref_ne_m)) or d.phase == "landed")
    assert d.phase == "landed" and d.ref_ne_m == pytest.approx([30.0, 20.0])
    assert min(ne[0] for ne in seen) > 14.0                    # it did not fly back to the take-off point


def test_the_daemon_s_settings_take_waypoints(tmp_path):
    from ftc_service.runtime.config import load_settings
    from ftc_service.errors import ConfigError

    path = tmp_path / "ftc.toml"
    path.write_text('[flight]\ntakeoff_s = 5.0\naltitude_m = 20.0\n'
                    '[[flight.waypoints]]\nnorth_m = 30.0\nalt_m = 20.0\nspeed_m_s = 4.0\n'
                    '[[flight.waypoints]]\nnorth_m = 30.0\neast_m = 10.0\nalt_m = 25.0\nhold_s = 2.0\n'
                    '[core.parachute]\nenabled = true\n')
    s = load_settings(path)
    assert s.flight.land_s is None and [w.north_m for w in s.flight.waypoints] == [30.0, 30.0]
    assert s.flight.waypoints[1].hold_s == 2.0 and s.core.parachute.enabled
    path.write_text('[flight]\ntakeoff_s = 5.0\naltitude_m = 20.0\n[[flight.waypoints]]\nnorth_m = 3.0\nalt_m = 99.0\n')
    with pytest.raises(ConfigError, match="alt_m"):
        load_settings(path)
