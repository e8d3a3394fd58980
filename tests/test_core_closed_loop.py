"""The core flying the SITL plant in process (the targets of docs/core.md, "Measured").

Durations are short where the physics allows it, so the whole module runs in well
under a minute; the full figures come from ``ftc simulate`` (docs/core.md).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.table import default_table
from sitl.plant import Plant
from sitl.scenario import load_scenario, parse_scenario
from ftc_service.control.core import FlightCore, FlightPlan
from ftc_service.harness.simulate import run_simulation
from ftc_service.offline.summary import read_state_csv
from ftc_service.control.telemetry import AttitudeSample, EscSample, PositionSample

AF = load_airframe("coax_octo_paper")
TABLE = default_table(AF)


def scenario(faults, *, esc_hz=100.0, duration=11.0, land=7.0, gusts=False, seed=1, name="test"):
    return parse_scenario({
        "name": name, "duration_s": duration, "seed": seed, "airframe": "coax_octo_paper",
        "flight": {"takeoff_s": 0.5, "altitude_m": 1.0, "land_s": land},
        "faults": [dict(t_s=t, motor=m, type=k, **({"effectiveness": e} if e is not None else {}))
                   for t, m, k, e in faults],
        "sitl": {"esc_telemetry_hz": esc_hz, "noise": True, "gusts": gusts},
    })


def fly(sc, tmp_path, **kw):
    return run_simulation(sc, tmp_path, airframe=AF, table=TABLE, **kw)


@pytest.mark.parametrize("channel", ["observer", "esc"])
@pytest.mark.parametrize("motor", range(1, 9))
def test_each_single_motor_failure_is_isolated(motor, channel, tmp_path):
    sc = scenario([(4.0 + 0.013 * motor, motor, "off", None)], esc_hz=0.0 if channel == "observer" else 100.0,
                  seed=motor)
    s = fly(sc, tmp_path)
    (f,) = s["faults"]
    assert f["correct"] and f["isolated_motor"] == motor and f["channel"] == channel
    assert f["latency_s"] <= (0.15 if channel == "observer" else 0.03)
    assert s["false_alarms"] == 0 and s["wrong_isolations"] == 0
    assert s["survived"] and s["landed"] and s["final_failed"] == [motor]


@pytest.mark.parametrize("name, channel, latency", [("paper-iros2015", "esc", 0.03),
                                                    ("paper-no-esc", "observer", 0.15)])
def test_the_paper_sequence(name, channel, latency, tmp_path):
    s = fly(load_scenario(name), tmp_path)
    assert [f["motor"] for f in s["faults"]] == [6, 2, 4, 8]
    assert all(f["correct"] and f["channel"] == channel for f in s["faults"])
    assert max(f["latency_s"] for f in s["faults"]) <= latency
    assert s["false_alarms"] == 0 and s["wrong_isolations"] == 0
    assert s["max_altitude_error_m"] <= 0.2 and s["max_tilt_deg"] <= 10.0
    assert s["survived"] and s["landed"] and s["final_failed"] == [2, 4, 6, 8]
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    switches = [e for e in events if e["kind"] == "mixer_switched"]
    assert [e["failed"] for e in switches] == [[6], [2, 6], [2, 4, 6], [2, 4, 6, 8]]
    assert all(e["status"] == "controllable" for e in switches)


def test_propeller_loss_is_invisible_to_rpm_and_caught_by_the_observer(tmp_path):
    s = fly(load_scenario("prop-loss"), tmp_path)
    (f,) = s["faults"]
    assert f["type"] == "prop_loss" and f["correct"] and f["channel"] == "observer"
    assert f["latency_s"] <= 0.15 and s["survived"] and s["false_alarms"] == 0


def test_half_thrust_partial_loss_is_detected_and_compensated(tmp_path):
    # a rotor at half its thrust keeps running: its command is scaled by the estimated
    # effectiveness (docs/core.md, partial losses), the motor is not cut
    s = fly(load_scenario("partial-loss"), tmp_path)
    (f,) = s["faults"]
    assert f["type"] == "partial" and f["detected_s"] is not None and f["isolated_motor"] is None
    assert f["compensated_motor"] == 3 and f["compensated_s"] - f["injected_s"] <= 0.3
    assert abs(f["effectiveness"] - 0.5) <= 0.1
    assert s["survived"] and s["landed"] and s["false_alarms"] == 0 and s["final_failed"] == []


def test_yaw_sacrificed_set_holds_altitude_and_position_while_yaw_turns(tmp_path):
    s = fly(load_scenario("yaw-sacrificed"), tmp_path)
    assert [f["motor"] for f in s["faults"]] == [1, 4] and all(f["correct"] for f in s["faults"])
    assert "yaw_sacrificed" in s["modes"] and s["final_failed"] == [1, 4]
    assert s["max_altitude_error_m"] <= 0.2 and s["survived"] and s["landed"]
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "degraded_mode" and e["failed"] == [1, 4] for e in events)
    st = read_state_csv(tmp_path / "state.csv")
    t = st["t_s"]
    m = (t > 21.0) & (t < 34.0)                       # after the second fault, before landing
    assert np.hypot(st["x_m"][m], st["y_m"][m]).max() < 0.15
    assert np.abs(st["z_m"][m] + 1.0).max() < 0.2
    yaw = np.unwrap(st["yaw_rad"][m])
    assert abs(yaw[-1] - yaw[0]) > np.radians(10.0)   # yaw is given up: it drifts


def test_no_false_alarm_in_ten_minutes_of_fault_free_flight_with_noise_and_gusts(tmp_path):
    sc = load_scenario("fault-free-10min")
    assert sc.duration_s >= 600.0 and sc.sitl.gusts and sc.sitl.noise
    s = fly(sc, tmp_path)
    assert s["false_alarms"] == 0 and s["wrong_isolations"] == 0 and s["faults"] == []
    assert s["survived"] and s["landed"] and s["final_failed"] == []
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert {e["kind"] for e in events} == {"mode_changed", "landed"}


@pytest.mark.parametrize("seed", [1, 4])
def test_interference_airframe_with_coasting_rotors_and_no_rpm_isolates_no_partner(seed, tmp_path):
    """coax_octo_interference, cut rotors freewheel, no rpm: for ~2 s after each cut the partner's
    efficiency is unknown. Seeds 1 and 4 once named the partner falsely (4 crashed)."""
    data = load_scenario("paper-no-esc").model_dump()
    data["airframe"] = "coax_octo_interference"
    data["sitl"]["plant"] = {"off_mode": "freewheel"}
    sc = parse_scenario(data)
    af = sc.load_airframe()
    s = run_simulation(sc, tmp_path, seed=seed, airframe=af, table=default_table(af))
    assert [f["isolated_motor"] for f in s["faults"]] == [6, 2, 4, 8]
    assert s["wrong_isolations"] == 0 and s["false_alarms"] == 0
    # motor 2's arm is opposite the arm of motor 6, whose partner the relief unloads, and so
    # unloaded as well: its smaller loss shows in 0.175-0.215 s (0.085-0.09 s with the
    # minimum-energy mixer, partner_relief = false; docs/core.md)
    assert max(f["latency_s"] for f in s["faults"]) <= 0.25
    assert s["survived"] and s["landed"] and s["final_failed"] == [2, 4, 6, 8]


def test_losing_a_whole_arm_starts_a_controlled_emergency_descent(tmp_path):
    """{1, 2} has a hover equilibrium but no authority (equilibrium_only): emergency mode, land."""
    sc = scenario([(4.0, 1, "off", None), (7.0, 2, "off", None)], duration=14.0, land=12.0)
    s = fly(sc, tmp_path)
    assert [f["isolated_motor"] for f in s["faults"]] == [1, 2] and s["wrong_isolations"] == 0
    assert s["modes"] == ["takeoff", "hover", "emergency", "landed"]
    assert s["survived"] and s["landed"] and s["final_failed"] == [1, 2]
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    (em,) = [e for e in events if e["kind"] == "emergency_mode"]
    assert em["t_s"] == pytest.approx(7.0, abs=0.05) and em["status"] == "equilibrium_only"
    truth = [json.loads(line) for line in (tmp_path / "truth.jsonl").read_text().splitlines()]
    touchdown = next(r for r in truth if r["kind"] == "touchdown" and r["t_s"] > 7.0)
    assert touchdown["t_s"] < 9.0 and touchdown["speed_m_s"] < 2.0      # down within 2 s, below crash speed


def fly_through_a_gap(esc: bool, at_return=None, until_s: float = 8.0, cut_at_s: float | None = None,
                      esc_lag: int = 0, command_lag: int = 0, faults=(), after_step=None):
    """Hover; no samples from 5.0 to 5.3 s (the plant flies on with the held command, or,
    from ``cut_at_s`` on, with its motors cut: an ESC failsafe). ``at_return(core, t_s)``
    runs after the first new ATTITUDE, before the step; the first ESC sample after the
    gap comes ``esc_lag`` periods after that ATTITUDE, and the vehicle holds its cut
    motors until the command of ``command_lag`` periods later. Returns the core, the plant and
    the kinds of the events from 5 s on (``faults``: the scenario's; ``after_step(core, s)``
    runs after each step with the plant's sample ``s``)."""
    from ftc_service.control.core import CoreConfig

    sc = scenario(list(faults), esc_hz=100.0 if esc else 0.0, duration=10.0, land=9.5)
    plant = Plant(AF, sc.plant_config(), seed=1)
    plant.schedule_scenario(sc)
    core = FlightCore(AF, TABLE, CoreConfig(use_esc=esc), plan=FlightPlan(**sc.flight.model_dump()))
    kinds = []
    for k in range(round(until_s / 0.005)):
        s = plant.sense()
        if cut_at_s is not None and abs(s.t_s - cut_at_s) < 1e-6:
            plant.set_command(np.zeros(AF.n_motors))
        if not 5.0 <= s.t_s < 5.3 - 1e-9:
            core.on_attitude(AttitudeSample(s.t_s, s.roll_rad, s.pitch_rad, s.yaw_rad, s.p_rad_s, s.q_rad_s,
                                            s.r_rad_s))
            if k % 4 == 0:
                core.on_position(PositionSample(s.t_s, s.pos_ned_m, s.vel_ned_m_s))
            if esc and k % 2 == 0 and not 5.3 - 1e-9 <= s.t_s < 5.3 + 0.005 * esc_lag - 1e-9:
                core.on_esc(EscSample(s.t_s, np.round(s.rpm)))
            if at_return is not None and abs(s.t_s - 5.3) < 1e-6:
                at_return(core, s.t_s)
            out = core.step(s.t_s)
            kinds += [e.kind for e in out.events if e.t_s >= 5.0]
            if after_step is not None:
                after_step(core, s)
            if cut_at_s is None or not 5.0 <= s.t_s < 5.3 + 0.005 * command_lag - 1e-9:
                plant.set_command(out.controls)
        plant.advance(0.005)
    return core, plant, kinds


@pytest.mark.parametrize("resume", [True, False])
def test_resume_after_a_telemetry_gap_keeps_the_observer_quiet(resume):
    """A 0.3 s telemetry gap in hover (the plant flies on with the held command): with
    resume() the next step restarts the observer and holds it off; without, the gap's
    model error is taken for a fault (the loss fit then refuses to name a rotor: the jump
    shows no whole loss of one, and the core lands)."""
    core, plant, kinds = fly_through_a_gap(False, FlightCore.resume if resume else None)
    assert not plant.crashed
    if resume:
        assert kinds == [] and core.failed == () and core.mode == "hover"
    else:
        assert "fault_detected" in kinds


@pytest.mark.parametrize("esc", [True, False])
@pytest.mark.parametrize("rebaseline", [True, False])
def test_rebaseline_after_a_gap_takes_the_jump_for_no_fault(rebaseline, esc):
    """The loop stood still for 0.3 s in hover (the daemon dropped the backlog), with and
    without rpm. With rebaseline() at the first new sample the detectors start from the
    measurements (observer, evidence windows, the ESC channel's motor-lag model) and do not
    hold off; without, the jump is taken for a fault."""
    core, plant, kinds = fly_through_a_gap(esc, FlightCore.rebaseline if rebaseline else None, until_s=6.0)
    assert not plant.crashed
    if rebaseline:
        assert kinds == [] and core.failed == () and core.mode == "hover"
        assert not core.detector.holding_off  # a fault right after is caught as usual
    else:
        # the observer detects; the loss fit refuses the isolation (the jump shows no
        # whole loss of a rotor), where before this fit it named a healthy motor
        assert "fault_detected" in kinds


def test_a_run_is_deterministic_per_seed(tmp_path):
    sc = scenario([(4.0, 3, "off", None)], esc_hz=0.0, duration=6.0, land=5.5)
    a = fly(sc, tmp_path / "a")
    b = fly(sc, tmp_path / "b")
    assert (tmp_path / "a" / "events.jsonl").read_bytes() == (tmp_path / "b" / "events.jsonl").read_bytes()
    assert (tmp_path / "a" / "state.csv").read_bytes() == (tmp_path / "b" / "state.csv").read_bytes()
    assert {k: v for k, v in a.items() if k not in ("wall_time_s", "realtime_factor")} == \
           {k: v for k, v in b.items() if k not in ("wall_time_s", "realtime_factor")}
    c = fly(sc, tmp_path / "c", seed=2)
    assert (tmp_path / "c" / "state.csv").read_bytes() != (tmp_path / "a" / "state.csv").read_bytes()


def test_mixer_switch_is_bumpless():
    """At the switch the integrators return to their value at the detection, and the command
    of that very step already comes from the new mixer (the failed motor gets nothing)."""
    sc = scenario([(4.0, 6, "off", None)], esc_hz=0.0, duration=5.0, land=4.9)
    plant = Plant(AF, sc.plant_config(), seed=1)
    plant.schedule_scenario(sc)
    core = FlightCore(AF, TABLE, plan=FlightPlan(**sc.flight.model_dump()))
    at_detect = at_switch = None
    for k in range(round(5.0 / 0.005)):
        s = plant.sense()
        core.on_attitude(AttitudeSample(s.t_s, s.roll_rad, s.pitch_rad, s.yaw_rad, s.p_rad_s, s.q_rad_s, s.r_rad_s))
        if k % 4 == 0:
            core.on_position(PositionSample(s.t_s, s.pos_ned_m, s.vel_ned_m_s))
        before = core.controller.snapshot()
        out = core.step(s.t_s)
        kinds = [e.kind for e in out.events]
        if "fault_detected" in kinds:
            at_detect = before
        if "mixer_switched" in kinds:
            at_switch = (core.controller.snapshot(), out.controls.copy())
        plant.set_command(out.controls)
        plant.advance(0.005)
    assert at_detect is not None and at_switch is not None
    snap, controls = at_switch
    # restored to the detection's value, then one integration step of this period
    # (ki <= 1.5 1/s^3, position error < 0.2 m, dt = 5 ms)
    assert np.allclose(snap, at_detect, atol=1.5 * 0.2 * 0.005)
    assert controls[5] == 0.0 and controls.sum() > 0


def test_esc_samples_arriving_between_steps_are_used_once():
    core = FlightCore(AF, TABLE, plan=FlightPlan(takeoff_s=0.0, altitude_m=1.0, land_s=10.0))
    core.on_attitude(AttitudeSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    core.on_position(PositionSample(0.0, np.zeros(3), np.zeros(3)))
    core.on_esc(EscSample(0.0, np.zeros(8)))
    out = core.step(0.0)
    assert out.mode == "takeoff" and out.failed == ()        # motors still spinning up: no verdict
    assert out.controls.shape == (8,) and ((0 <= out.controls) & (out.controls <= 1)).all()


def restart_from_journal(core, t_s):
    """What a restarted daemon does at its first ATTITUDE: fly on from the journal."""
    core.restore_flight(core.flight_state(), t_s)


@pytest.mark.parametrize("esc_lag, command_lag", [(0, 3), (3, 3)])
@pytest.mark.parametrize("at_return", [FlightCore.rebaseline, restart_from_journal])
def test_motors_cut_by_the_vehicle_during_a_gap_are_no_motor_failure(at_return, esc_lag, command_lag):
    """The vehicle's ESC failsafe cut the motors for the last 0.15 s of a 0.3 s gap (a
    restart or a stall slower than the failsafe), motor 6 failed before. The rotors spin
    up again only when a command reaches the vehicle: until they settle the motor-lag
    model takes the measured speeds, so the ESC channel sees no lead of the model over
    the rotors (before, it led by up to 100 rad/s, and a restart in CI isolated a healthy
    motor where fewer than three rotors were checked). Whether the first rpm sample
    after the gap comes with the ATTITUDE or three periods later (the first command
    reaches the vehicle three periods late): no motor taken for failed."""
    lead = []

    def after_step(core, s):
        if 5.3 + 0.005 * esc_lag - 1e-9 <= s.t_s < 5.45 and round(s.t_s / 0.005) % 2 == 0:
            lead.append(max(abs(core.actuators.omega_rad_s[i] - round(s.rpm[i]) * np.pi / 30)
                            for i in range(AF.n_motors) if i != 5))

    core, plant, kinds = fly_through_a_gap(True, at_return, until_s=6.5, cut_at_s=5.15, esc_lag=esc_lag,
                                           command_lag=command_lag, faults=[(4.0, 6, "off", None)],
                                           after_step=after_step)
    assert "fault_isolated" not in kinds and core.failed == (6,), kinds
    assert not plant.crashed and core.mode == "hover"
    assert lead and max(lead) < 1.0, lead


def test_a_rotor_that_fails_right_after_a_held_gap_is_judged_at_once():
    """The vehicle held its command through the gap (no failsafe): the model runs on from
    the measured speeds, and a rotor that stops 50 ms after the gap is isolated by rpm
    within 50 ms."""
    isolated_at = []

    def after_step(core, s):
        if core.failed and not isolated_at:
            isolated_at.append(s.t_s)

    core, plant, kinds = fly_through_a_gap(True, FlightCore.rebaseline, until_s=6.0, faults=[(5.35, 3, "off", None)],
                                           after_step=after_step)
    assert core.failed == (3,) and not plant.crashed
    assert 5.35 < isolated_at[0] <= 5.4, isolated_at
