"""A stuck motor (rotor speed frozen): ESC isolation, allocation around its thrust, safe landing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.effectiveness import effectiveness_matrix, hover_wrench
from mixers.table import default_table
from sitl.scenario import load_scenario, parse_scenario
from ftc_service.control.core import FlightCore, FlightPlan
from ftc_service.harness.simulate import run_simulation
from ftc_service.control.isolation import RPM_TO_RAD_S, EscConfig, EscMonitor
from ftc_service.control.model import ActuatorModel
from ftc_service.control.supervisor import Reconfiguration

AF = load_airframe("coax_octo_paper")
TABLE = default_table(AF)
HEALTHY = [True] * 8
W_HOVER = AF.hover_speed_rad_s


def rpm_of(w):
    return np.asarray(w, dtype=float) / RPM_TO_RAD_S


def test_a_flat_speed_away_from_the_model_is_stuck_in_either_direction():
    cfg = EscConfig()
    for side in (+1, -1):
        esc = EscMonitor(AF, cfg)
        expected = np.full(8, W_HOVER)
        measured = expected.copy()
        measured[2] = W_HOVER + side * 0.12 * W_HOVER      # beyond both tolerances, held flat
        found = [esc.update_kinds(rpm_of(measured), expected, HEALTHY) for _ in range(cfg.stuck_samples)]
        assert found[:-1] == [[]] * (cfg.stuck_samples - 1)   # a low flat speed is not called "off"
        assert found[-1] == [(3, "stuck")]
        assert esc.stuck_speed_rad_s[3] == pytest.approx(measured[2])


def test_all_rotors_lagging_their_model_together_is_not_stuck():
    """A shift common to every rotor (commands applied late, a stalled loop in real time: seen
    in an end-to-end run at the end of the climb) is a timing mismatch, not eight stuck rotors.
    The model's speeds fall towards hover while the measured ones still hold, each rotor a
    little differently; one really stuck rotor among them is still found."""
    esc = EscMonitor(AF)
    measured = np.full(8, 1.08 * W_HOVER) + np.linspace(-2.0, 2.0, 8)   # flat: the last command held
    found = []
    for k in range(30):
        expected = np.full(8, W_HOVER * (1.08 - 0.004 * min(k, 10)))      # the model moves on
        found += esc.update_kinds(rpm_of(measured), expected, HEALTHY)
    assert found == []
    esc = EscMonitor(AF)
    for k in range(30):
        expected = np.full(8, W_HOVER * (1.08 - 0.004 * min(k, 10)))
        tracking = expected + np.linspace(-2.0, 2.0, 8)
        tracking[4] = 1.08 * W_HOVER                                    # motor 5 ignores its command
        found += esc.update_kinds(rpm_of(tracking), expected, HEALTHY)
    assert found and set(found) == {(5, "stuck")}   # (the core marks it failed at the first one)


def test_a_rotor_slowing_down_is_off_and_a_healthy_noisy_one_is_nothing():
    esc = EscMonitor(AF)
    expected = np.full(8, W_HOVER)
    rng = np.random.default_rng(4)
    for _ in range(3000):      # 30 s of 100 Hz rpm with the SITL's noise (10 rpm, ~1 rad/s)
        assert esc.update_kinds(rpm_of(expected + rng.normal(0, 10 * RPM_TO_RAD_S, 8)), expected, HEALTHY) == []
    braking = expected.copy()
    out = []
    for k in range(1, 4):      # motor lag 0.03 s: the cut rotor loses ~28 % per 10 ms
        braking[5] = W_HOVER * np.exp(-0.01 * k / AF.rotor.time_constant_s)
        out.append(esc.update_kinds(rpm_of(braking), expected, HEALTHY))
    assert out[0] == [] and out[1] == [(6, "off")]


def test_the_actuator_model_flies_a_stuck_rotor_at_its_speed_whatever_it_is_commanded():
    w_stuck = 1.15 * W_HOVER
    act = ActuatorModel(AF)
    act.set_failed((3,), {3: w_stuck})
    controls = np.full(8, 0.4)
    controls[2] = 0.0                                  # commanding it changes nothing
    for _ in range(400):                               # 2 s: the others reach their steady speed
        wrench = act.advance(0.005, controls)
    w = act.commanded_speed(np.full(8, 0.4))
    w[2] = w_stuck
    expected = effectiveness_matrix(AF, ()) @ (AF.thrust_coefficient * w ** 2)   # all eight turning
    assert wrench == pytest.approx(expected, rel=1e-9, abs=1e-12)
    spin = np.array([m.spin for m in sorted(AF.motors, key=lambda m: m.number)], dtype=float)
    assert act.omega_r == pytest.approx(float(spin @ w))


def test_allocation_around_the_stuck_thrust_meets_the_whole_wrench():
    core = FlightCore(AF, TABLE, None, FlightPlan(takeoff_s=1, altitude_m=1, land_s=12))
    w_stuck = 1.3 * W_HOVER
    core.supervisor.failed = (3,)
    core._reconfigure(1.0, Reconfiguration((3,), "controllable", "full", {3: w_stuck}), [])
    B = effectiveness_matrix(AF, ())
    t_stuck = AF.thrust_coefficient * w_stuck ** 2
    for v in (hover_wrench(AF), hover_wrench(AF) * 0.8 + np.array([0, 0.05, -0.03, 0.01])):
        c = core.allocation._allocate_around_stuck(v, core.actuators.stuck)
        assert c[2] * AF.max_thrust_n == pytest.approx(t_stuck)
        assert B @ (c * AF.max_thrust_n) == pytest.approx(v, abs=1e-6)   # stuck rotor included


def events_of(path):
    return [json.loads(line) for line in (path / "events.jsonl").read_text().splitlines()]


def test_the_shipped_stuck_motor_scenario_isolates_motor_3_by_rpm_and_lands(tmp_path):
    s = run_simulation(load_scenario("stuck-motor"), tmp_path, airframe=AF, table=TABLE)
    (f,) = s["faults"]
    assert f["type"] == "stuck" and f["isolated_motor"] == 3 and f["correct"] and f["channel"] == "esc"
    # the hover command sits on the stuck speed; the landing (12 s) moves it away
    assert 12.0 <= f["isolated_s"] <= 12.1
    assert s["false_alarms"] == 0 and s["wrong_isolations"] == 0
    assert s["survived"] and s["landed"] and s["max_altitude_error_m"] <= 0.2 and s["max_tilt_deg"] < 3.0
    (iso,) = [e for e in events_of(tmp_path) if e["kind"] == "fault_isolated"]
    assert iso["source"] == "esc" and iso["fault"] == "stuck"
    assert iso["speed_rad_s"] == pytest.approx(W_HOVER, rel=0.03)


def sc(faults, name="stuck-test", airframe="coax_octo_paper"):
    return parse_scenario({
        "name": name, "duration_s": 16.0, "seed": 1, "airframe": airframe,
        "flight": {"takeoff_s": 1.0, "altitude_m": 1.0, "land_s": 12.0},
        "faults": [dict(t_s=t, motor=m, type=k) for t, m, k in faults],
        "sitl": {"esc_telemetry_hz": 100, "noise": True, "gusts": False},
    })


@pytest.mark.parametrize("airframe", ["coax_octo_paper", "coax_octo_interference"])
def test_stuck_during_the_climb_is_caught_when_the_command_falls_to_hover(airframe, tmp_path):
    af = load_airframe(airframe)
    s = run_simulation(sc([(1.8, 2, "stuck")], airframe=airframe), tmp_path, airframe=af,
                       table=TABLE if af is AF else default_table(af))
    (f,) = s["faults"]
    assert f["correct"] and f["channel"] == "esc" and f["latency_s"] < 1.5
    assert s["survived"] and s["landed"] and s["max_altitude_error_m"] <= 0.2 and s["max_tilt_deg"] < 3.0


def test_stuck_rotor_whose_command_rises_is_stuck_not_off_and_the_set_descends(tmp_path):
    """Motor 4 stops, its partner 3 (stuck at hover speed) is commanded up: measured below the
    model but flat, so "stuck"; {3, 4} has no law, so a controlled descent with 3's thrust known."""
    s = run_simulation(sc([(4.0, 3, "stuck"), (6.0, 4, "off")]), tmp_path, airframe=AF, table=TABLE)
    assert [(f["motor"], f["isolated_motor"], f["correct"]) for f in s["faults"]] == [(3, 3, True), (4, 4, True)]
    assert s["faults"][0]["isolated_s"] < 6.15   # 8 ESC samples at 100 Hz after the command moves
    ev = events_of(tmp_path)
    assert [e.get("fault") for e in ev if e["kind"] == "fault_isolated"] == [None, "stuck"]
    assert any(e["kind"] == "emergency_mode" for e in ev)
    assert s["survived"] and s["landed"] and s["max_tilt_deg"] < 5.0


def test_stuck_after_an_off_fault_keeps_flying_on_the_known_thrust(tmp_path):
    # motor 3 (not 2 or 5: with 1 off, the partner relief holds 2 and the opposite arm's 5 at
    # constant commands, so a rotor stuck there turns as commanded, harmless and invisible)
    s = run_simulation(sc([(3.0, 1, "off"), (5.0, 3, "stuck")]), tmp_path, airframe=AF, table=TABLE)
    assert [f["isolated_motor"] for f in s["faults"]] == [1, 3] and s["wrong_isolations"] == 0
    assert s["survived"] and s["landed"] and s["max_altitude_error_m"] <= 0.2


def test_all_rotors_slowing_together_is_not_off_and_one_among_them_is():
    """The vehicle's own failsafe cut every motor during a stall of the loop, just before the
    commands came back: all eight rotors slow down together, below the model. That common
    dip is no motor failure; one rotor slowing while the others follow the model still is."""
    expected = np.full(8, W_HOVER)
    spread = np.linspace(-2.0, 2.0, 8)
    esc = EscMonitor(AF)
    found = []
    for k in range(1, 5):
        braking = W_HOVER * np.exp(-0.01 * k / AF.rotor.time_constant_s) + spread
        found += esc.update_kinds(rpm_of(braking), expected, HEALTHY)
    assert found == []
    esc = EscMonitor(AF)
    one_off = expected + spread
    out = []
    for k in range(1, 4):
        one_off[5] = W_HOVER * np.exp(-0.01 * k / AF.rotor.time_constant_s)
        out.append(esc.update_kinds(rpm_of(one_off), expected, HEALTHY))
    assert out[0] == [] and out[1] == [(6, "off")]
