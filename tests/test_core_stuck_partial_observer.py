"""Observer only (no rpm telemetry): a stuck rotor is not taken for the diagonal's loss, and a
partial loss is flown on with its estimated effectiveness (issue 22, items 4 and 5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.bank import law_bank
from mixers.effectiveness import effectiveness_matrix, hover_wrench
from mixers.table import default_table
from sitl.scenario import parse_scenario
from ftc_service.control.allocation import TableAllocation
from ftc_service.control.loss_fit import _stuck_fit
from ftc_service.control.model import ActuatorModel
from ftc_service.harness.simulate import run_simulation
from ftc_service.offline.summary import match_faults

AF = load_airframe("coax_octo_paper")
TABLE = default_table(AF)


def test_the_stuck_hypothesis_recovers_the_constant_thrust_of_a_synthetic_window():
    """Rotor k turns at 1.9 N while the model has it follow a falling command: the rate errors
    are g_k (T t - S_k(t)), the down speed errors gz_k (T t - Sz_k); the closed form gives T
    back and leaves no cost."""
    dt, n = 0.005, 40
    t = dt * np.arange(1, n + 1)
    t_model = 1.9 - 8.0 * t                         # the command falls (N)
    s_k = np.cumsum(t_model) * dt
    g_k = np.array([-3.9, 3.9, 0.3])
    gz_k = -1.0 / 1.6
    e = g_k[None, :] * (1.9 * t - s_k)[:, None]
    ez = gz_k * (1.9 * t - s_k)
    w = np.array([1 / 0.03 ** 2, 1 / 0.03 ** 2, 1 / 0.12 ** 2])
    cost, t_n = _stuck_fit(e, w, g_k, s_k, t, ez, 1 / 0.015 ** 2, gz_k, s_k, t)
    assert t_n == pytest.approx(1.9, rel=1e-9) and cost == pytest.approx(0.0, abs=1e-12)


def test_a_partially_failed_rotor_is_compensated_by_its_command_and_the_wrench_is_met():
    """Allocation with the rotor's column of B scaled by its effectiveness, in closed form:
    the law's thrusts with the weak rotor's divided by it give B diag(eta) c' = v."""
    bank = law_bank(AF, TABLE)
    alloc = TableAllocation(AF, bank, lambda m: AF.partners[m])
    v = hover_wrench(AF) + np.array([0.0, 0.05, -0.03, 0.01])
    c0 = np.asarray(alloc.allocate(v, {}), dtype=float)
    alloc.set_effectiveness(3, 0.7)
    c = np.asarray(alloc.allocate(v, {}), dtype=float)
    assert c[2] == pytest.approx(c0[2] / 0.7) and np.delete(c, 2) == pytest.approx(np.delete(c0, 2))
    eta = np.ones(8)
    eta[2] = 0.7
    b = effectiveness_matrix(AF)
    assert b @ (eta * c * AF.max_thrust_n) == pytest.approx(v, abs=1e-9)
    alloc.set_effectiveness(3, 1.0)
    assert np.asarray(alloc.allocate(v, {}), dtype=float) == pytest.approx(c0)


def test_the_actuator_model_scales_a_weak_rotors_thrust_and_drag_at_the_same_speed():
    act, weak = ActuatorModel(AF, reaction_torque=False), ActuatorModel(AF, reaction_torque=False)
    weak.set_effectiveness(5, 0.8)
    c = np.full(8, 0.4)
    for _ in range(200):
        w_full, w_weak = act.advance(0.005, c), weak.advance(0.005, c)
    assert weak.omega_rad_s == pytest.approx(act.omega_rad_s)
    b = effectiveness_matrix(AF)
    t_rotor = AF.thrust_coefficient * float(act.omega_rad_s[4]) ** 2
    assert w_full - w_weak == pytest.approx(0.2 * t_rotor * b[:, 4], rel=1e-6)
    assert list(weak.effectiveness) == [1, 1, 1, 1, 0.8, 1, 1, 1]


def test_a_compensation_is_no_isolation_in_the_fault_table():
    truth = [{"kind": "fault_injected", "t_s": 10.0, "motor": 3, "type": "partial"}]
    events = [{"t_s": 10.2, "kind": "fault_detected"},
              {"t_s": 10.3, "kind": "fault_compensated", "motor": 3, "effectiveness": 0.71},
              {"t_s": 12.0, "kind": "fault_compensated", "motor": 3, "effectiveness": 0.69},
              {"t_s": 13.0, "kind": "fault_compensated", "motor": 6, "effectiveness": 0.9}]
    (f,), false_alarms, wrong = match_faults(truth, events)
    assert (f["isolated_s"], f["compensated_s"], f["compensated_motor"], f["effectiveness"]) == (None, 10.3, 3, 0.71)
    assert f["wrong_compensated"] == 1 and false_alarms == 0 and wrong == 0
    (g,), _, _ = match_faults(truth, events[:1])
    assert "compensated_s" not in g and "wrong_compensated" not in g


def leg(fault: dict, airframe: str = "coax_octo_paper", seed: int = 1, leg_m: float = 30.0) -> object:
    """The climb to 10 m (about 12 s), a leg north at 3 m/s, the landing at its end; no rpm."""
    return parse_scenario({
        "name": "observer-leg", "duration_s": 40.0 + leg_m / 3.0, "seed": seed, "airframe": airframe,
        "flight": {"takeoff_s": 2.0, "altitude_m": 10.0,
                   "waypoints": [{"north_m": leg_m, "alt_m": 10.0, "speed_m_s": 3.0}]},
        "faults": [fault], "sitl": {"esc_telemetry_hz": 0, "noise": True, "gusts": False}})


def hover10(fault: dict, airframe: str = "coax_octo_paper", seed: int = 1) -> object:
    """A hover at 10 m, the landing at 20 s; no rpm."""
    return parse_scenario({
        "name": "observer-hover-10m", "duration_s": 36.0, "seed": seed, "airframe": airframe,
        "flight": {"takeoff_s": 2.0, "altitude_m": 10.0, "land_s": 20.0},
        "faults": [fault], "sitl": {"esc_telemetry_hz": 0, "noise": True, "gusts": False}})


def flown(scenario, tmp_path, airframe: str = "coax_octo_paper") -> dict:
    af = load_airframe(airframe)
    return run_simulation(scenario, tmp_path, airframe=af, table=TABLE if airframe == "coax_octo_paper" else None)


@pytest.mark.parametrize("motor", [3, 8])
def test_a_stuck_rotor_at_10_m_in_hover_names_no_wrong_motor_and_lands(motor, tmp_path):
    """Stuck at its hover speed at 15 s: nothing shows until the landing (20 s) lowers the
    commands; the diagonal's loss is never named (the vehicle rises where it would sink),
    the stuck rotor is isolated as stuck or the vehicle lands without switching."""
    s = flown(hover10({"t_s": 15.0, "motor": motor, "type": "stuck"}), tmp_path)
    (f,) = s["faults"]
    assert f["isolated_motor"] in (None, motor) and s["wrong_isolations"] == 0
    assert set(s["final_failed"]) <= {motor}
    assert s["survived"] and s["outcome"] == "landed" and s["touchdown_speed_m_s"] <= 1.5


@pytest.mark.parametrize("motor,airframe", [(1, "coax_octo_paper"), (6, "coax_octo_interference")])
def test_a_stuck_rotor_at_the_start_of_a_leg_names_no_wrong_motor_and_lands(motor, airframe, tmp_path):
    """Stuck as the vehicle accelerates into the leg (the commands move): no crash, no wrong motor."""
    s = flown(leg({"t_s": 13.0, "motor": motor, "type": "stuck"}, airframe), tmp_path, airframe)
    (f,) = s["faults"]
    assert f["isolated_motor"] in (None, motor) and s["wrong_isolations"] == 0
    assert set(s["final_failed"]) <= {motor}
    assert s["survived"] and s["outcome"] == "landed" and s["touchdown_speed_m_s"] <= 1.5


@pytest.mark.parametrize("motor", [2, 7])
def test_a_rotor_stuck_below_its_command_is_never_compensated_on_its_partner(motor, tmp_path):
    """Stuck at the leg's start, then commanded above its stuck thrust: the arm shows a small
    loss that the yaw residual does not pick (its timeout does). The partner is compensated
    only if the fit's yaw channel picks it; seed 11 compensated the partner in both (and motor 1's)."""
    s = flown(leg({"t_s": 14.5, "motor": motor, "type": "stuck"}, seed=11, leg_m=60.0), tmp_path)
    (f,) = s["faults"]
    assert f["isolated_motor"] in (None, motor) and f.get("compensated_motor") in (None, motor)
    assert s["wrong_isolations"] == 0 and s["survived"] and s["outcome"] == "landed"


@pytest.mark.parametrize("eta,motor,airframe", [(0.7, 5, "coax_octo_paper"), (0.8, 2, "coax_octo_paper"),
                                                (0.7, 3, "coax_octo_interference")])
def test_a_partial_loss_on_a_leg_is_compensated_and_the_leg_flown_to_its_end(eta, motor, airframe, tmp_path):
    """No rpm can see it (the same speed): the observer's check measures the missing part of
    the rotor's thrust, the allocation compensates it, the rotor keeps running, no motor is
    cut and the vehicle lands at the end of the leg, not where the loss happened."""
    s = flown(leg({"t_s": 14.0, "motor": motor, "type": "partial", "effectiveness": eta}, airframe),
              tmp_path, airframe)
    (f,) = s["faults"]
    assert f["compensated_motor"] == motor and f["isolated_s"] is None and s["wrong_isolations"] == 0
    assert f["effectiveness"] == pytest.approx(eta, abs=0.08) and f["compensated_s"] - f["injected_s"] < 0.6
    assert s["final_failed"] == [] and "wrong_compensated" not in f
    assert s["survived"] and s["outcome"] == "landed" and s["touchdown_speed_m_s"] <= 1.5
    north, east, _ = s["touchdown_ned_m"]
    assert math.hypot(north - 30.0, east) < 1.5


def test_a_rotor_estimated_too_weak_is_estimated_anew_and_the_leg_flown_on(tmp_path):
    """The interference airframe's estimate of a 0.7 loss is low (0.6, motor 1, seed 1, the
    60 m leg of ``sitl/campaigns/observer-partial.toml``): the compensated rotor gives more
    than its estimate, which shows as a loss on the opposite arm. Its own fit (a negative
    loss scale) and "that rotor stuck" explain it equally while its command barely moves;
    the tie goes to the new estimate (once per rotor), not to a landing: it used to land
    18 m into the leg."""
    s = flown(leg({"t_s": 14.5, "motor": 1, "type": "partial", "effectiveness": 0.7},
                  "coax_octo_interference", leg_m=60.0), tmp_path, "coax_octo_interference")
    (f,) = s["faults"]
    assert f["compensated_motor"] == 1 and f["isolated_s"] is None and s["wrong_isolations"] == 0
    assert f["effectiveness"] < 0.65 and f["effectiveness_final"] == pytest.approx(0.7, abs=0.05)
    assert s["final_failed"] == [] and "wrong_compensated" not in f
    assert s["survived"] and s["outcome"] == "landed" and s["touchdown_speed_m_s"] <= 1.5
    north, east, _ = s["touchdown_ned_m"]
    assert math.hypot(north - 60.0, east) < 1.5
