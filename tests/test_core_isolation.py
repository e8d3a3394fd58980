"""Isolation logic (observer and ESC channels), the octo detector's state machine and the supervisor."""

from __future__ import annotations

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.table import default_table
from ftc_service.control.isolation import (RPM_TO_RAD_S, EscConfig, EscMonitor, IsolationConfig, ObserverIsolator,
                                   YawReference, residual_signatures)
from ftc_service.control.core import FlightCore
from ftc_service.control.detectors.base import DetectorInput
from ftc_service.control.telemetry import AttitudeSample, EscSample

AF = load_airframe("coax_octo_paper")
TABLE = default_table(AF)
HEALTHY = [True] * 8
W = np.full(8, AF.hover_speed_rad_s)
DT = 0.005


def feed(iso, residual_of_t, yaw_of_t, healthy=HEALTHY, omega=W, seconds=1.0):
    """Run the isolator on synthetic residuals; return the verdicts with their times."""
    out = []
    for k in range(round(seconds / DT)):
        t = k * DT
        v = iso.update(t, DT, residual_of_t(t), yaw_of_t(t), healthy, omega)
        if v is not None:
            out.append((round(t, 3), v))
            if v.kind != "detected":       # the supervisor restarts the observer here
                break
    return out


def fault_residuals(motor, slope=5.0, t0=0.1):
    """Residual ramps after t0 with the derived signature of a thrust loss on ``motor``."""
    sig = residual_signatures(AF)[:, motor - 1]

    def r(t):
        ramp = max(0.0, t - t0) * slope
        return [0.0, 0.0, 0.0, sig[3] * ramp, sig[4] * ramp, 0.0]
    return r, sig[5]


@pytest.mark.parametrize("motor", range(1, 9))
def test_arm_from_roll_and_pitch_then_rotor_from_the_yaw_sign(motor):
    iso = ObserverIsolator(AF)
    r, s6 = fault_residuals(motor)
    verdicts = feed(iso, r, lambda t: s6 * max(0.0, t - 0.1) * 1.0)
    kinds = [v.kind for _, v in verdicts]
    assert kinds == ["detected", "isolated"]
    assert verdicts[1][1].motor == motor and verdicts[1][1].extra["by"] == "yaw"


def test_a_single_healthy_rotor_on_the_arm_is_isolated_without_waiting_for_yaw():
    iso = ObserverIsolator(AF)
    r, _ = fault_residuals(5)
    healthy = [m != 6 for m in range(1, 9)]
    verdicts = feed(iso, r, lambda t: 0.0, healthy=healthy)
    assert verdicts[-1][1].kind == "isolated" and verdicts[-1][1].motor == 5
    assert verdicts[-1][1].extra["by"] == "arm"


def test_a_rotor_commanded_near_zero_cannot_be_the_fault():
    iso = ObserverIsolator(AF)
    r, _ = fault_residuals(3)
    omega = W.copy()
    omega[3] = 0.2 * W[3]            # motor 4 barely turning: thrust 4 % of motor 3's
    verdicts = feed(iso, r, lambda t: 0.0, omega=omega)
    assert verdicts[-1][1].motor == 3 and verdicts[-1][1].extra["by"] == "arm"


def test_without_yaw_evidence_the_rotor_is_forced_after_the_timeout():
    cfg = IsolationConfig(yaw_timeout_s=0.2)
    iso = ObserverIsolator(AF, cfg)
    r, s6 = fault_residuals(1)
    verdicts = feed(iso, r, lambda t: s6 * 0.01)     # right sign, below threshold
    t_iso, v = verdicts[-1]
    assert v.motor == 1 and v.extra["forced"] is True
    assert t_iso > 0.3


def test_a_blip_that_named_an_arm_and_went_is_cleared_at_the_yaw_timeout_not_forced():
    """Issue 22: a blip of the residuals right after a hold-off (interference airframe, no
    rpm, seed 7) named arm 1 and faded; the yaw decision forced at the timeout isolated
    healthy motor 2. A lost rotor's roll and pitch residual stays (above)."""
    iso = ObserverIsolator(AF, IsolationConfig(yaw_timeout_s=0.2))
    r, s6 = fault_residuals(1)
    verdicts = feed(iso, lambda t: r(t) if t < 0.2 else [0.0] * 6, lambda t: s6 * 0.01)
    assert [v.kind for _, v in verdicts] == ["detected", "cleared"]
    assert "is gone" in verdicts[-1][1].extra["reason"]


def test_residuals_off_the_diagonals_are_cleared_after_the_timeout():
    iso = ObserverIsolator(AF, IsolationConfig(isolation_timeout_s=0.3))
    verdicts = feed(iso, lambda t: [0.0, 0.0, 0.0, 0.5 if t > 0.1 else 0.0, 0.0, 0.0], lambda t: 0.0)
    assert [v.kind for _, v in verdicts] == ["detected", "cleared"]


def test_a_signature_on_an_arm_with_no_healthy_motor_is_rejected():
    iso = ObserverIsolator(AF)
    r, _ = fault_residuals(7)
    healthy = [m not in (7, 8) for m in range(1, 9)]
    verdicts = feed(iso, r, lambda t: 0.0, healthy=healthy)
    assert [v.kind for _, v in verdicts] == ["detected", "rejected"]


def test_noise_below_threshold_never_detects():
    rng = np.random.default_rng(1)
    iso = ObserverIsolator(AF)
    noise = rng.normal(0.0, 0.03, (4000, 6))
    noise[:, :3] *= 0.05
    verdicts = feed(iso, lambda t: list(noise[round(t / DT)]), lambda t: 0.0, seconds=19.9)
    assert verdicts == []


def test_yaw_reference_turns_a_torque_deficit_into_a_signed_residual_and_ignores_a_bias():
    ref = YawReference(DT, 0.5, 0.015, 0.2)
    ref.reset(0.0)
    r_true = 0.0
    vals = []
    for k in range(400):
        t = k * DT
        accel_true = 0.2 - (0.8 if t >= 1.0 else 0.0)   # an unmodelled bias, then a deficit
        r_true += accel_true * DT
        vals.append(ref.update(DT, r_true, 0.0))
    assert abs(vals[int(0.99 / DT)]) < 0.02             # the slow bias has cancelled
    assert vals[int(1.15 / DT)] < -0.05                 # the deficit shows within 0.15 s


def test_esc_monitor_needs_consecutive_low_samples_above_the_minimum_speed():
    esc = EscMonitor(AF, EscConfig(samples=2))
    good = W / RPM_TO_RAD_S
    low = good.copy()
    low[2] *= 0.5
    assert esc.update(low, W, HEALTHY) == []
    assert esc.update(good, W, HEALTHY) == []            # the count restarts
    assert esc.update(low, W, HEALTHY) == []
    assert esc.update(low, W, HEALTHY) == [3]
    slow = W * 0.1                                      # below min_speed_fraction: no judgement
    esc2 = EscMonitor(AF)
    for _ in range(5):
        assert esc2.update(np.zeros(8), slow, HEALTHY) == []
    assert esc2.update(low, W, [m != 3 for m in range(1, 9)]) == []   # known failed motor ignored


def supervisor():
    """A core whose octo detector and supervisor the tests drive period by period."""
    return FlightCore(AF, TABLE)


LEVEL = AttitudeSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def period(core, t, rpm=None, events=None):
    """One period of the detector (observer off: no height) and the supervisor; the reconfiguration."""
    inp = DetectorInput(t, DT, LEVEL, EscSample(t, rpm) if rpm is not None else None, None, True,
                        np.full(8, 0.5), np.zeros(4), W, 0.0, core.failed)
    events = [] if events is None else events
    recon = core._judge(t, core.detector.step(inp), events)
    if recon is not None:
        core._reconfigure(t, recon, events)
    return recon


def esc_fail(core, t, motors):
    rpm = W / RPM_TO_RAD_S
    for m in motors:
        rpm[m - 1] = 0.0
    events = []
    recon = None
    for k in range(2):
        recon = period(core, t + k * 0.01, rpm, events) or recon
    return recon, events


def test_supervisor_successive_faults_switch_mixers_and_report_modes():
    core = supervisor()
    recon, events = esc_fail(core, 10.0, [6])
    assert [e.kind for e in events] == ["fault_detected", "fault_isolated", "mixer_switched"]
    assert events[1].motor == 6 and events[1].source == "esc" and events[2].failed == (6,)
    assert recon.failed == (6,) and recon.control_mode == "full" and core.detector.holding_off
    recon, events = esc_fail(core, 20.0, [1, 4])          # {1, 4, 6}: yaw given up
    assert recon.failed == (1, 4, 6) and recon.status == "yaw_sacrificed"
    assert "degraded_mode" in [e.kind for e in events] and core.control_mode == "yaw_sacrificed"
    recon, events = esc_fail(core, 30.0, [5])             # {1, 4, 5, 6}: arm 3 lost
    assert recon.control_mode == "emergency" and "emergency_mode" in [e.kind for e in events]
    assert core.allocator is core.laws.best_effort((1, 4, 5, 6))


def test_supervisor_refuses_an_isolation_of_a_known_failed_motor():
    core = supervisor()
    esc_fail(core, 1.0, [2])
    events = []
    assert core.supervisor.isolate(2.0, [2], "observer", events, {}) is None
    assert [e.kind for e in events] == ["isolation_rejected"] and core.failed == (2,)


def test_supervisor_holds_off_then_asks_for_an_observer_restart():
    core = supervisor()
    esc_fail(core, 1.0, [2])
    det = core.detector
    verdicts = []
    zeros = [0.0] * 6
    big = [0.0, 0.0, 0.0, 5.0, 5.0, 0.0]
    healthy = [m != 2 for m in range(1, 9)]
    assert det._observer_step(1.2, DT, big, 0.0, W, healthy, verdicts) is False   # held off
    assert verdicts == []
    assert det._observer_step(1.01 + det.config.holdoff_s + DT, DT, zeros, 0.0, W, healthy, verdicts) is True
    assert det.state == "monitor"


def test_status_of_sets_beyond_the_table_is_uncontrollable():
    sup = supervisor().supervisor
    assert sup.status_of(()) == "controllable"
    assert sup.status_of((1, 2)) == "equilibrium_only"
    assert sup.status_of((1, 2, 3, 4, 5)) == "uncontrollable"


def test_an_arm_whose_only_rotor_has_an_uncertain_thrust_needs_a_larger_residual():
    """Motor 6 failed, motor 5's thrust uncertain (6 may coast): a residual on arm 3 that the
    uncertainty could explain (filtered r4, r5 below uncertain_arm_min_rad_s) names nobody."""
    healthy = [m != 6 for m in range(1, 9)]
    sig = residual_signatures(AF)[:, 4]
    small = [0.0, 0.0, 0.0, 0.25 * sig[3], 0.25 * sig[4], 0.0]      # beyond 0.2: detected
    iso = ObserverIsolator(AF, IsolationConfig(isolation_timeout_s=0.3))
    iso.uncertain = frozenset({5})
    verdicts = feed(iso, lambda t: small if t > 0.1 else [0.0] * 6, lambda t: 0.0, healthy=healthy)
    assert [v.kind for _, v in verdicts] == ["detected", "cleared"]
    iso.uncertain = frozenset()                                       # the same residual, thrust known
    verdicts = feed(iso, lambda t: small if t > 0.1 else [0.0] * 6, lambda t: 0.0, healthy=healthy)
    assert verdicts[-1][1].kind == "isolated" and verdicts[-1][1].motor == 5
    iso.uncertain = frozenset({5})                                    # a real loss keeps growing
    r, _ = fault_residuals(5)
    t_iso, v = feed(iso, r, lambda t: 0.0, healthy=healthy)[-1]
    assert v.kind == "isolated" and v.motor == 5 and t_iso < 0.2


def test_the_arm_opposite_a_rotor_of_uncertain_thrust_needs_a_larger_residual_too():
    """Motor 6 failed, motor 5's thrust uncertain: 5 giving more than the model has it give
    (6 braked where the model assumed the middle efficiency) has the signature of a
    deficit on the opposite arm (1, 2). Below uncertain_arm_min_rad_s that names nobody
    (it cut a healthy third rotor in 9 of 240 simultaneous pairs on the interference
    airframe); a real loss on that arm keeps growing and is isolated as fast."""
    healthy = [m != 6 for m in range(1, 9)]
    sig = residual_signatures(AF)[:, 4]
    excess = [0.0, 0.0, 0.0, -0.25 * sig[3], -0.25 * sig[4], 0.0]
    iso = ObserverIsolator(AF, IsolationConfig(isolation_timeout_s=0.3, yaw_timeout_s=0.1))
    iso.uncertain = frozenset({5})
    verdicts = feed(iso, lambda t: excess if t > 0.1 else [0.0] * 6, lambda t: 0.0, healthy=healthy)
    assert [v.kind for _, v in verdicts] == ["detected", "cleared"]
    iso.uncertain = frozenset()                                       # the same residual, thrust known
    verdicts = feed(iso, lambda t: excess if t > 0.1 else [0.0] * 6, lambda t: 0.0, healthy=healthy)
    assert verdicts[-1][1].kind == "isolated" and verdicts[-1][1].motor in (1, 2)
    for motor in (1, 2):                                              # a real loss keeps growing
        iso.uncertain = frozenset({5})
        r, yaw = fault_residuals(motor)
        t_iso, v = feed(iso, r, lambda t: 0.2 * yaw if t > 0.1 else 0.0, healthy=healthy)[-1]
        assert v.kind == "isolated" and v.motor == motor and t_iso < 0.2, (motor, t_iso, v)
