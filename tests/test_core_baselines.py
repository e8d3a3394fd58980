"""The baselines on the detector and allocation interfaces: px4, ardupilot, none, oracle.

Known answers for the parts (pseudo-inverse exactness, PX4's first-failure rule, ArduPilot's
priorities and motor-lost check), then short closed-loop flights of each baseline.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.effectiveness import effectiveness_matrix, hover_wrench
from mixers.table import default_table
from sitl.scenario import parse_scenario
from ftc_service import cli
from ftc_service.control.allocation import AllocationStrategy, Reconfiguration, TableAllocation
from ftc_service.control.allocation_baselines import ArduPilotConfig, ArduPilotMixer, Px4Allocation
from ftc_service.runtime.config import load_settings
from ftc_service.control.core import CoreConfig
from ftc_service.runtime.daemon_cli import build_core
from ftc_service.control.detectors import registry
from ftc_service.control.detectors.base import Detector, DetectorInput, VerdictKind
from ftc_service.control.detectors.ardupilot import ArduPilotDetector
from ftc_service.control.detectors.px4 import Px4Detector
from ftc_service.errors import ConfigError
from ftc_service.harness.simulate import run_simulation
from ftc_service.control.modes import ControlMode, TableStatus
from ftc_service.control.parts import build_parts
from ftc_service.control.telemetry import AttitudeSample, EscSample

AF = load_airframe("coax_octo_paper")
TABLE = default_table(AF)
B_CMD = effectiveness_matrix(AF, ()) * AF.max_thrust_n      # wrench per unit of command
HOVER = hover_wrench(AF)
LEVEL = AttitudeSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def scenario(faults, *, esc_hz=100.0, duration=9.0, land=8.0, seed=1):
    return parse_scenario({
        "name": "baseline", "duration_s": duration, "seed": seed, "airframe": "coax_octo_paper",
        "flight": {"takeoff_s": 0.5, "altitude_m": 1.0, "land_s": land},
        "faults": [{"t_s": t, "motor": m, "type": k} for t, m, k in faults],
        "sitl": {"esc_telemetry_hz": esc_hz, "noise": True},
    })


def fly(sc, tmp_path, detector):
    s = run_simulation(sc, tmp_path, airframe=AF, table=TABLE, detector=detector)
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    return s, events


def kinds(events, kind):
    return [e for e in events if e["kind"] == kind]


# ----- the parts -----------------------------------------------------------------------
@pytest.mark.parametrize("name", registry.names())
def test_every_detector_builds_parts_that_meet_the_interfaces(name):
    parts = build_parts(name, AF, TABLE, CoreConfig())
    assert isinstance(parts.detector, Detector) and parts.detector.name == name
    assert isinstance(parts.allocation, AllocationStrategy)
    u = parts.allocation.allocate(HOVER, {})
    assert B_CMD @ u == pytest.approx(HOVER, abs=1e-6)         # every law flies the hover exactly


def test_px4_removes_the_first_failed_motor_only():
    alloc = Px4Allocation(AF, build_parts("px4", AF, TABLE, CoreConfig()).laws)
    v = HOVER + np.array([0.0, 0.02, -0.01, 0.003])
    assert B_CMD @ alloc.allocate(v, {}) == pytest.approx(v, abs=1e-9)
    assert alloc.plan((3,), TableStatus.CONTROLLABLE).switches
    mode = alloc.configure(1.0, Reconfiguration((3,), TableStatus.CONTROLLABLE, ControlMode.FULL, {}), {}, [])
    assert mode == ControlMode.FULL and alloc.handled == (3,)
    u = alloc.allocate(v, {})
    assert u[2] == 0.0 and B_CMD @ u == pytest.approx(v, abs=1e-9)   # pseudo-inverse without column 3
    plan = alloc.plan((3, 6), TableStatus.CONTROLLABLE)
    assert not plan.switches and "first" in plan.reason
    alloc.configure(2.0, Reconfiguration((3, 6), TableStatus.CONTROLLABLE, ControlMode.FULL, {}, switched=False),
                    {}, [])
    assert alloc.handled == (3,) and alloc.allocate(v, {})[5] > 0.0    # the second is left untouched
    fresh = Px4Allocation(AF, alloc.laws)
    assert not fresh.plan((1, 2), TableStatus.EQUILIBRIUM_ONLY).switches  # two at once: not handled


def test_px4_desaturation_keeps_roll_and_pitch_and_gives_up_yaw_first():
    alloc = Px4Allocation(AF, build_parts("px4", AF, TABLE, CoreConfig()).laws)
    v = HOVER + np.array([0.0, 0.05, 0.0, 0.5])                 # far more yaw than the motors have
    u = alloc.allocate(v, {})
    assert u.min() >= 0.0 and u.max() <= 1.0
    w = B_CMD @ u
    assert w[1] == pytest.approx(v[1], rel=1e-6) and w[2] == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < w[3] < v[3]


def test_ardupilot_mixer_is_the_pseudo_inverse_until_it_saturates_then_yaw_goes_first():
    # the mixer alone: no attitude gain, no rate integrator (test below)
    plain = ArduPilotConfig(attitude_gain=1.0, rate_i_time_s=0.0)
    mixer = ArduPilotMixer(AF, build_parts("ardupilot", AF, TABLE, CoreConfig()).laws, plain)
    v = HOVER + np.array([0.0, 0.02, -0.01, 0.002])
    assert B_CMD @ mixer.allocate(v, {}) == pytest.approx(v, abs=1e-9)
    big_yaw = HOVER + np.array([0.0, 0.05, 0.0, 0.5])
    w = B_CMD @ mixer.allocate(big_yaw, {})
    assert w[1] == pytest.approx(0.05, rel=1e-6) and w[3] < 0.5   # roll kept, yaw limited
    assert mixer.plan((6,), TableStatus.CONTROLLABLE).switches is False


def test_ardupilot_rate_loop_scales_roll_and_pitch_and_integrates_them_up_to_imax():
    cfg = ArduPilotConfig(attitude_gain=0.8, rate_i_time_s=1.0, rate_imax=0.5)
    mixer = ArduPilotMixer(AF, build_parts("ardupilot", AF, TABLE, CoreConfig()).laws, cfg, 0.005)
    plain = ArduPilotMixer(AF, mixer.laws, ArduPilotConfig(attitude_gain=1.0, rate_i_time_s=0.0), 0.005)
    v = HOVER + np.array([0.0, 0.02, -0.01, 0.0])
    roll, pitch = (float(v[k + 1]) * plain._input_scale[k] for k in range(2))
    for n in range(1, 201):                                    # one second of 5 ms periods
        u = mixer.allocate(v, {})
    # after n periods: 0.8 x (1 + n x 0.005 / 1 s) of each input, the integrator below imax
    expect = [0.8 * float(v[k]) * (1.0 + 200 * 0.005) for k in (1, 2)]   # moments (N m)
    assert abs(0.8 * roll * 200 * 0.005) < 0.5
    assert mixer.rate_i == pytest.approx([0.8 * roll * 1.0, 0.8 * pitch * 1.0], rel=1e-9)
    w = B_CMD @ u
    assert w[1] == pytest.approx(expect[0], rel=1e-6) and w[2] == pytest.approx(expect[1], rel=1e-6)
    for _ in range(10_000):                                    # a deficit that lasts: bounded
        mixer.allocate(HOVER + np.array([0.0, 0.05, 0.0, 0.0]), {})
    assert mixer.rate_i[0] == pytest.approx(0.5)
    mixer.accel_loop(0.005, 1.0, None, motors_on=False)        # disarmed: the integrators start afresh
    assert mixer.rate_i == [0.0, 0.0]


def _ardupilot_steps(det, mixer, t0, n, *, throttle_in, vel_up):
    """``n`` periods of 5 ms with motor 5 asking for far more than the rest; the verdicts."""
    verdicts = []
    for k in range(n):
        t = t0 + k * 0.005
        mixer.outputs = np.full(8, 0.4)
        mixer.outputs[4] = 1.3
        mixer.throttle_in, mixer.vel_up_m_s = throttle_in, vel_up
        inp = DetectorInput(t, 0.005, LEVEL, None, 1.0, True, np.clip(mixer.outputs, 0, 1), np.zeros(4),
                            np.zeros(8), 0.0, ())
        mixer._thrust_demand_n = float(HOVER[0])   # the loop's target: hover, no acceleration
        verdicts += [(round(t, 4), v) for v in det.step(inp)]
    return verdicts


def test_ardupilot_flags_the_motor_with_the_highest_output_and_boosts_on_thrust_loss_only():
    mixer = ArduPilotMixer(AF, build_parts("ardupilot", AF, TABLE, CoreConfig()).laws)
    det = ArduPilotDetector(mixer)
    # unbalanced, but the throttle at hover: flagged, never boosted (Copter::thrust_loss_check)
    verdicts = _ardupilot_steps(det, mixer, 0.0, 400, throttle_in=0.4, vel_up=-0.5)
    assert [v.motors for _, v in verdicts if v.kind == VerdictKind.DETECTED] == [(5,)]
    assert not mixer.thrust_boost and not mixer.thrust_balanced
    # climbing at 95 % throttle: no thrust loss either
    assert _ardupilot_steps(det, mixer, 2.0, 400, throttle_in=0.95, vel_up=0.1) == []
    # at 95 % throttle and descending for 1 s: the boost, and the report naming motor 5
    verdicts = _ardupilot_steps(det, mixer, 4.0, 400, throttle_in=0.95, vel_up=-0.1)
    isolated = [(t, v.motors) for t, v in verdicts if v.kind == VerdictKind.ISOLATED]
    assert isolated == [(5.0, (5,))] and mixer.thrust_boost


def test_ardupilot_acceleration_loop_integrates_the_thrust_the_model_misses():
    mixer = ArduPilotMixer(AF, build_parts("ardupilot", AF, TABLE, CoreConfig()).laws)
    mass, g = AF.body.mass_kg, AF.body.gravity_m_s2
    mixer.allocate(HOVER * 1.1, {})                # asks for 0.1 g up ...
    for k in range(5):                             # ... and the speed never changes: 0.981 m/s^2 missing
        mixer.accel_loop(0.02, 1.0, 0.0, True)
    # PSC_ACCZ_I 1.0: 0.1 throttle per (m/s^2 s); the first sample only starts the loop
    assert mixer.throttle_i == pytest.approx(0.1 * (1.1 * g - g) * 0.02 * 4, rel=1e-9)
    assert mass > 0
    before = mixer.throttle_i
    u = mixer.allocate(HOVER * 1.1, {})
    assert u.mean() == pytest.approx(mixer._throttle_per_n * HOVER[0] * 1.1 + before, rel=1e-9)
    mixer.throttle_upper = True                    # at a throttle limit it may only shrink
    mixer.accel_loop(0.02, 1.0, 0.0, True)
    assert mixer.throttle_i == before
    mixer.accel_loop(0.02, 1.0, None, False)       # motors off: reset
    assert mixer.throttle_i == 0.0 and mixer.vel_up_m_s is None


def test_px4_detector_needs_current_above_command_for_the_hold_time():
    det = Px4Detector(8)
    cmd = np.full(8, 0.5)
    found = []
    for k in range(30):
        t = 1.0 + k * 0.01
        cur = np.full(8, 2.9)
        if t >= 1.05:
            cur[3] = 0.0                                         # motor 4 draws nothing from 1.05 s
        inp = DetectorInput(t, 0.01, LEVEL, EscSample(t, np.full(8, 3000.0), cur), 1.0, True, cmd, np.zeros(4),
                            np.zeros(8), 0.0, ())
        found += [(round(t, 3), v) for v in det.step(inp) if v.kind == VerdictKind.ISOLATED]
    assert [(t, v.motors) for t, v in found] == [(1.16, (4,))]   # held > FD_ACT_MOT_TOUT = 100 ms
    det2 = Px4Detector(8)
    for k in range(30):                                          # rpm only, no current: nothing, ever
        t = 1.0 + k * 0.01
        inp = DetectorInput(t, 0.01, LEVEL, EscSample(t, np.zeros(8)), 1.0, True, cmd, np.zeros(4),
                            np.zeros(8), 0.0, ())
        assert det2.step(inp) == []


def test_table_allocation_plans_the_table_status_mode():
    alloc = build_parts("octo", AF, TABLE, CoreConfig()).allocation
    assert isinstance(alloc, TableAllocation)
    assert alloc.plan((1, 4, 6), TableStatus.YAW_SACRIFICED).control_mode == ControlMode.YAW_SACRIFICED
    assert alloc.plan((1, 2), TableStatus.EQUILIBRIUM_ONLY).control_mode == ControlMode.EMERGENCY


# ----- flights -------------------------------------------------------------------------
def test_px4_isolates_a_single_off_motor_by_current_removes_it_and_ignores_a_second(tmp_path):
    s, events = fly(scenario([(3.0, 6, "off"), (5.5, 2, "off")]), tmp_path, "px4")
    assert s["detector"] == "px4" and s["survived"]
    first, second = s["faults"]
    assert first["isolated_motor"] == 6 and first["channel"] == "esc" and 0.1 <= first["latency_s"] <= 0.13
    assert second["isolated_motor"] == 2                      # reported ...
    switched = kinds(events, "mixer_switched")
    assert [e["failed"] for e in switched] == [[6]]           # ... but only the first is removed
    assert [e["failed"] for e in kinds(events, "failure_unhandled")] == [[2, 6]]
    assert s["wrong_isolations"] == 0 and s["false_alarms"] == 0


def test_px4_detects_nothing_without_esc_telemetry(tmp_path):
    s, events = fly(scenario([(3.0, 6, "off")], esc_hz=0.0, duration=5.0, land=4.5), tmp_path, "px4")
    assert kinds(events, "fault_detected") == [] and s["faults"][0]["isolated_motor"] is None


def test_ardupilot_never_switches_the_mixer_and_flags_the_lost_motor(tmp_path):
    s, events = fly(scenario([(3.0, 6, "off")]), tmp_path, "ardupilot")
    assert kinds(events, "mixer_switched") == [] and s["detector"] == "ardupilot"
    assert [e["motor"] for e in kinds(events, "fault_detected")] == [6]
    # one motor lost, the throttle far from 90 %: no thrust-loss report, as ArduCopter
    assert s["faults"][0]["isolated_motor"] is None and s["survived"]


def test_ardupilot_holds_height_after_two_motors_of_one_spin(tmp_path):
    # 6 and 2 turn the same way: the mixer still commands them, the throttle the model asks
    # for is short, and ArduPilot's acceleration loop makes it up (the stand-in once sank here)
    sc = parse_scenario({
        "name": "two", "duration_s": 36.0, "seed": 1, "airframe": "coax_octo_paper",
        "flight": {"takeoff_s": 2.0, "altitude_m": 5.0, "land_s": 35.0},
        "faults": [{"t_s": 18.0, "motor": 6, "type": "off"}, {"t_s": 26.0, "motor": 2, "type": "off"}],
        "sitl": {"esc_telemetry_hz": 0.0, "noise": True}})
    s, _ = fly(sc, tmp_path, "ardupilot")
    z = np.loadtxt(tmp_path / "state.csv", delimiter=",", skiprows=1, usecols=(0, 3))
    window = (z[:, 0] >= 26.0) & (z[:, 0] < 34.0)
    assert s["survived"] and -z[window, 1].min() > 4.5


def test_oracle_isolates_at_the_injection_time_exactly(tmp_path):
    s, _ = fly(scenario([(3.0, 6, "off"), (4.0025, 2, "off")]), tmp_path, "oracle")
    on_grid, off_grid = s["faults"]
    assert on_grid["isolated_s"] == on_grid["injected_s"] == 3.0 and on_grid["latency_s"] == 0.0
    assert off_grid["isolated_motor"] == 2 and off_grid["isolated_s"] == 4.005   # the first period after
    assert s["survived"] and s["wrong_isolations"] == 0


def test_none_never_isolates(tmp_path):
    s, events = fly(scenario([(3.0, 6, "off")], duration=6.0, land=5.5), tmp_path, "none")
    assert kinds(events, "fault_isolated") == [] and kinds(events, "fault_detected") == []
    assert s["final_failed"] == [] and s["detector"] == "none"


def test_simulate_takes_the_detector_and_the_daemon_refuses_the_oracle(tmp_path, capsys, monkeypatch):
    sc = tmp_path / "s.toml"
    sc.write_text('name = "s"\nduration_s = 2.0\nseed = 1\n[flight]\ntakeoff_s = 0.5\naltitude_m = 1.0\n'
                  'land_s = 1.5\n')
    assert cli.main(["simulate", "--scenario", str(sc), "--out", str(tmp_path / "o"), "--json",
                     "--detector", "ardupilot"]) == 0
    assert json.loads(capsys.readouterr().out)["detector"] == "ardupilot"
    with pytest.raises(SystemExit) as bad:
        cli.main(["simulate", "--scenario", str(sc), "--detector", "magic"])
    assert bad.value.code == 2
    with pytest.raises(ConfigError, match="oracle.*only in ftc simulate"):
        load_settings(detector="oracle")
    monkeypatch.setenv("FTC_DETECTOR", "px4")
    assert build_core(load_settings()).detector.name == "px4"
