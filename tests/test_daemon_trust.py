"""Trust nothing from the link: the guarded vehicle clock, the input checks, the guard
around the core's step and the GCS relay's limits, in process (memory transport,
manual wall clock, the SITL plant as the vehicle).

Each attack is one packet or a short burst of what the issue measured taking the
vehicle down; the daemon must keep flying the real stream, isolate nothing, stay up,
and count every dropped packet.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from ftc_service.runtime.clock import BOOT_MS_WRAP_S, ClockVerdict, VehicleClock
from ftc_service.runtime.daemon import DaemonOptions
from ftc_service.control.events import read_events
from ftc_service.runtime.inputs import GYRO_RANGE_RAD_S
from ftc_service.control.safety import HOLD_PERIODS, SafeCommand
from ftc_service.control.telemetry import AttitudeSample, EscSample, PositionSample
from mixers.allocators import make_allocator
from sitl.esc_status import pack_esc_status
from sitl.plant import Plant
from test_daemon_loop import AIRFRAME, PERIOD_S, TABLE, drain, new_core, start

pytestmark = pytest.mark.timeout(120)


# ----------------------------------------------------------------- the clock alone
def test_clock_quarantines_a_jump_ahead_and_keeps_the_real_stream():
    c = VehicleClock(0.005, tolerance_s=0.1, reboot_samples=5)
    c.lockstep = False
    assert c.offer(1.0, 10.0) == (ClockVerdict.ACCEPTED, 1.0)
    assert c.offer(1.005, 10.005)[0] is ClockVerdict.ACCEPTED
    assert c.offer(101.0, 10.006)[0] is ClockVerdict.QUARANTINED   # 100 s ahead of the wall
    assert c.offer(1.2, 10.01)[0] is ClockVerdict.QUARANTINED      # 0.195 s ahead: beyond 0.1
    assert c.now_s == 1.005
    assert c.offer(1.01, 10.01)[0] is ClockVerdict.ACCEPTED        # the real stream flies on
    assert c.offer(1.01, 10.02)[0] is ClockVerdict.STALE           # a repeat
    # after a wall-clock gap the vehicle may be that much further on
    assert c.offer(2.0, 11.0)[0] is ClockVerdict.ACCEPTED and c.restarts == 0


def test_clock_adopts_a_new_time_base_after_n_agreeing_samples_only():
    c = VehicleClock(0.005, tolerance_s=0.1, reboot_samples=5)
    c.lockstep = False
    c.offer(50.0, 100.0)
    # a vehicle reboot: its stamps restart near 0 and run with the wall clock
    verdicts = [c.offer(0.005 * k, 100.01 + 0.005 * k)[0] for k in range(1, 6)]
    assert verdicts == [ClockVerdict.STALE] * 4 + [ClockVerdict.REBOOT]
    assert c.now_s == 0.025 and c.restarts == 1
    # a candidate interrupted by one sample of the current base starts over
    for k in range(4):
        c.offer(500.0 + 0.005 * k, 100.06 + 0.005 * k)
    assert c.offer(0.03, 100.08)[0] is ClockVerdict.ACCEPTED
    assert c.offer(500.05, 100.085)[0] is ClockVerdict.QUARANTINED and c.restarts == 1
    # five agreeing forged stamps sent in one burst do not span the wall time of five samples
    c2 = VehicleClock(0.005, tolerance_s=0.1, reboot_samples=5)
    c2.lockstep = False
    c2.offer(1.0, 10.0)
    assert {c2.offer(300.0 + 0.005 * k, 10.001)[0] for k in range(10)} == {ClockVerdict.QUARANTINED}
    assert c2.now_s == 1.0


def test_clock_in_lockstep_predicts_one_period_after_the_last():
    c = VehicleClock(0.005, tolerance_s=0.01, reboot_samples=3)
    c.lockstep = True
    c.offer(2.0, 0.0)
    # the wall clock says nothing in lockstep: 10 s of wall time allow no jump
    assert c.offer(2.5, 10.0)[0] is ClockVerdict.QUARANTINED
    assert c.offer(2.005, 10.0)[0] is ClockVerdict.ACCEPTED
    assert c.offer(2.019, 10.0)[0] is ClockVerdict.ACCEPTED          # within period + tolerance
    assert c.offer(2.036, 10.0)[0] is ClockVerdict.QUARANTINED
    assert [c.offer(7.0 + 0.005 * k, 10.0)[0] for k in range(3)][-1] is ClockVerdict.REBOOT


def test_clock_unwraps_time_boot_ms_and_a_forged_stamp_near_2_32_cannot_blind_it():
    c = VehicleClock(0.005, tolerance_s=0.1, reboot_samples=5)
    c.lockstep = False
    c.offer(1.0, 0.0)
    forged = (2**32 - 1) / 1000.0
    assert c.offer(forged, 0.001)[0] is ClockVerdict.QUARANTINED and c.now_s == 1.0
    assert c.offer(1.005, 0.005)[0] is ClockVerdict.ACCEPTED
    # a vehicle up for 49.7 days: time_boot_ms wraps to 0 and the clock runs on
    c = VehicleClock(0.005, tolerance_s=0.1, reboot_samples=5)
    c.lockstep = False
    c.offer(BOOT_MS_WRAP_S - 0.005, 0.0)
    assert c.offer(0.0, 0.005) == (ClockVerdict.ACCEPTED, BOOT_MS_WRAP_S)
    assert c.offer(0.005, 0.01) == (ClockVerdict.ACCEPTED, BOOT_MS_WRAP_S + 0.005)
    assert c.unwrap(0.005) == BOOT_MS_WRAP_S + 0.005 and c.restarts == 0


# ------------------------------------------------------------- the daemon, attacked
def heartbeat(vehicle, lockstep: bool = True) -> bytes:
    v = vehicle.mav
    return v.heartbeat_encode(mavlink.MAV_TYPE_OCTOROTOR, mavlink.MAV_AUTOPILOT_GENERIC,
                              mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(lockstep), 3).pack(v)


async def settle() -> None:
    for _ in range(3):
        await asyncio.sleep(0)


def altitude_error(vehicle) -> float:
    return abs(-vehicle.plant.sense().pos_ned_m[2] - 1.0)


def attack_run(tmp_path, attack, airborne: int = 500, after: int = 200, options=None):
    """Fly to a hover (lockstep by hand), run ``attack(vehicle, t_s)``, fly on; return
    (daemon, vehicle, commands after the attack, sent right after the attack)."""
    async def main():
        daemon, task, vehicle, _ = await start(tmp_path, options)
        vehicle.link.send_nowait(heartbeat(vehicle))
        await vehicle.fly(airborne)
        sent = await attack(vehicle, vehicle.plant.sense().t_s)
        commands = await vehicle.fly(after)
        assert not task.done()
        daemon.request_stop("test")
        assert await asyncio.wait_for(task, 5) == 0
        return daemon, vehicle, commands, sent

    return asyncio.run(main())


def stamp_ms(t_s: float) -> int:
    return round(t_s * 1e3)


def test_one_attitude_far_ahead_is_quarantined_and_the_real_stream_flies_on(tmp_path):
    # it used to move the clock: every later real ATTITUDE was stale, telemetry lost, crash
    async def attack(vehicle, t_s):
        v = vehicle.mav
        vehicle.link.send_nowait(v.attitude_encode(stamp_ms(t_s + 100.0), 0, 0, 0, 0, 0, 0).pack(v))
        vehicle.link.send_nowait(v.attitude_encode(2**32 - 5, 0, 0, 0, 0, 0, 0).pack(v))  # near 2^32
        await settle()
        return drain(vehicle.link)

    daemon, vehicle, commands, sent = attack_run(tmp_path, attack)
    assert not any(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for m in sent)  # not flown
    s = daemon.summary()
    assert s["input_drops"]["quarantined"] == 2 and s["periods"] == 700
    assert s["missed_periods"] == 0 and s["telemetry_losses"] == 0 and s["vehicle_reboots"] == 0
    assert s["vehicle_time_s"] == pytest.approx(3.495) and s["vehicle_lockstep"] is True
    assert daemon.core.controller.phase == "hover"  # the flight plan did not jump
    assert altitude_error(vehicle) < 0.2


def test_one_position_far_ahead_never_moves_the_clock(tmp_path):
    async def attack(vehicle, t_s):
        v = vehicle.mav
        vehicle.link.send_nowait(v.local_position_ned_encode(stamp_ms(t_s + 100.0), 0, 0, -1, 0, 0, 0).pack(v))
        vehicle.link.send_nowait(v.local_position_ned_encode(2**32 - 5, 0, 0, -1, 0, 0, 0).pack(v))
        vehicle.link.send_nowait(v.local_position_ned_encode(stamp_ms(t_s) - 1000, 0, 0, -1, 0, 0, 0).pack(v))
        await settle()
        return drain(vehicle.link)

    daemon, vehicle, commands, _ = attack_run(tmp_path, attack)
    s = daemon.summary()
    assert s["input_drops"]["position_time"] == 3 and s["periods"] == 700
    assert s["vehicle_time_s"] == pytest.approx(3.495) and s["missed_periods"] == 0
    assert altitude_error(vehicle) < 0.2 and daemon.core.failed == ()


def test_absurd_body_rates_angles_and_positions_are_dropped_not_given_to_the_core(tmp_path):
    # one ATTITUDE with an absurd body rate raised out of FlightCore.step (daqp) and ended
    # the daemon with exit 1 in flight
    async def attack(vehicle, t_s):
        v, t = vehicle.mav, stamp_ms(t_s)
        for rates in ((1e10, 0, 0), (0, -3e38, 0), (0, 0, GYRO_RANGE_RAD_S * 1.01)):
            vehicle.link.send_nowait(v.attitude_encode(t + 1, 0, 0, 0, *rates).pack(v))
        vehicle.link.send_nowait(v.attitude_encode(t + 1, 4.0, 0, 0, 0, 0, 0).pack(v))
        vehicle.link.send_nowait(v.attitude_encode(t + 1, 0, 1.6, 0, 0, 0, 0).pack(v))
        vehicle.link.send_nowait(v.local_position_ned_encode(t + 1, 500.0, 0, -1, 0, 0, 0).pack(v))  # 500 m in 1 ms
        vehicle.link.send_nowait(v.local_position_ned_encode(t + 2, 0, 0, -1, 0, 0, 300.0).pack(v))
        vehicle.link.send_nowait(v.local_position_ned_encode(t + 3, 1e30, 0, 0, 0, 0, 0).pack(v))
        await settle()
        return drain(vehicle.link)

    daemon, vehicle, commands, sent = attack_run(tmp_path, attack)
    assert not any(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for m in sent)
    d = daemon.summary()["input_drops"]
    assert (d["gyro_range"], d["angle_range"], d["position_jump"], d["position_range"]) == (3, 2, 1, 2)
    assert daemon.summary()["core_errors"] == 0 and daemon.core.failed == ()
    assert altitude_error(vehicle) < 0.2


def fake_esc_burst(vehicle, t_s: float, offsets_s) -> int:
    """ESC_STATUS pairs that say motor 3 stopped, at t_s + each offset; packets sent."""
    s = vehicle.plant.sense()
    rpm = [int(r) for r in s.rpm]
    rpm[2] = 0
    n = 0
    for dt in offsets_s:
        vehicle.link.send_nowait(pack_esc_status(vehicle.mav, t_s + dt, 0, rpm[:4]))
        vehicle.link.send_nowait(pack_esc_status(vehicle.mav, t_s + dt, 4, rpm[4:]))
        n += 2
    return n


def test_a_few_dozen_fake_esc_status_do_not_isolate_a_healthy_motor(tmp_path):
    # stamped ahead of the vehicle, they made the core take every real sample for an old
    # one, so the fakes were consecutive evidence: motor 3 isolated after two of them
    counts = {}

    async def attack(vehicle, t_s):
        sent = 0
        for k in range(12):
            sent += fake_esc_burst(vehicle, t_s, [100.0 + k])          # far ahead
            sent += fake_esc_burst(vehicle, t_s, [-2.0 + 0.01 * k])    # far behind
            if k % 2:
                await vehicle.fly(1)
        sent += fake_esc_burst(vehicle, vehicle.plant.sense().t_s, [0.0005 * k for k in range(12)])  # a burst now
        counts["sent"] = sent
        await settle()
        return []

    daemon, vehicle, commands, _ = attack_run(tmp_path, attack)
    assert daemon.core.failed == ()
    kinds = [e["kind"] for e in read_events(tmp_path / "events.jsonl")]
    assert "fault_isolated" not in kinds and "fault_detected" not in kinds
    d = daemon.summary()["input_drops"]
    assert counts["sent"] == 2 * (12 + 12 + 12)
    # the 48 far ones are dropped by their time; the burst at "now" is in time (each newer
    # than the last) and cannot be told from the vehicle's, but the core judges one ESC
    # sample per period, the newest, and the next real one supersedes it
    assert 48 <= d["esc_time"] <= 50
    assert altitude_error(vehicle) < 0.2


def test_the_core_does_not_judge_esc_samples_that_do_not_belong_to_the_step(tmp_path):
    # the same attack one level down: the daemon's checks switched off, the core alone
    # must not take future-stamped rpm as evidence nor real samples for old ones
    async def attack(vehicle, t_s):
        vehicle.daemon.inputs.esc_half = lambda *args: True
        vehicle.daemon.inputs.esc = lambda sample: True
        for k in range(24):  # one before every frame: half of them before a frame without rpm
            fake_esc_burst(vehicle, t_s, [100.0 + k])
            await vehicle.fly(1)
        return []

    async def main():
        daemon, task, vehicle, _ = await start(tmp_path)
        vehicle.daemon = daemon
        vehicle.link.send_nowait(heartbeat(vehicle))
        await vehicle.fly(500)
        await attack(vehicle, vehicle.plant.sense().t_s)
        await vehicle.fly(100)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon

    daemon = asyncio.run(main())
    assert daemon.core.failed == ()


def test_a_replayed_old_attitude_is_stale_and_isolates_nothing(tmp_path):
    async def attack(vehicle, t_s):
        v, t = vehicle.mav, stamp_ms(t_s)
        for back_ms in (5, 100, 1500):  # the last period, and older ones with a wild attitude
            vehicle.link.send_nowait(v.attitude_encode(t - back_ms, 0.5, -0.5, 1.0, 3.0, -3.0, 2.0).pack(v))
        await settle()
        return drain(vehicle.link)

    daemon, vehicle, commands, sent = attack_run(tmp_path, attack)
    assert not any(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for m in sent)
    s = daemon.summary()
    assert s["vehicle_stale"] == 3 and s["vehicle_reboots"] == 0 and daemon.core.failed == ()
    assert altitude_error(vehicle) < 0.2


def test_a_vehicle_reboot_is_adopted_after_n_samples_and_reported(tmp_path):
    async def main():
        daemon, task, vehicle, clock = await start(tmp_path, DaemonOptions(clock_reboot_samples=4))
        vehicle.link.send_nowait(heartbeat(vehicle))
        await vehicle.fly(50)  # on the ground, before the take-off
        vehicle.plant = Plant(AIRFRAME, seed=4)  # the vehicle restarts: its clock from 0
        for k in range(3):  # lockstep: the daemon holds the stream with its last command
            vehicle.plant.advance(PERIOD_S)
            await vehicle.link.send(vehicle.frame())
            await settle()
        assert daemon.stats.vehicle_reboots == 0
        vehicle.plant.advance(PERIOD_S)
        await vehicle.fly(20)  # the fourth agreeing sample: adopted, flown
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon, vehicle

    daemon, vehicle = asyncio.run(main())
    events = read_events(tmp_path / "events.jsonl")
    reboot = [e for e in events if e["kind"] == "vehicle_reboot"]
    assert len(reboot) == 1 and reboot[0]["previous_t_s"] == pytest.approx(0.245)
    assert "FTC: vehicle time base changed (reboot)" in vehicle.texts()
    s = daemon.summary()
    assert s["vehicle_reboots"] == 1 and s["missed_periods"] == 0


def test_an_exception_in_the_core_is_a_core_error_and_a_safe_command_never_an_exit(tmp_path):
    broken = {"until": 0}

    async def attack(vehicle, t_s):
        core = vehicle.daemon.core
        real_step = core.step

        def step(t):
            if broken["until"] > 0:
                broken["until"] -= 1
                raise RuntimeError("boom in the allocator")
            return real_step(t)

        core.step = step
        broken["until"] = HOLD_PERIODS + 5
        return await vehicle.fly(HOLD_PERIODS + 5)

    async def main():
        daemon, task, vehicle, _ = await start(tmp_path)
        vehicle.daemon = daemon
        vehicle.link.send_nowait(heartbeat(vehicle))
        good = await vehicle.fly(500)
        during = await attack(vehicle, 0)
        after = await vehicle.fly(200)
        assert not task.done()
        daemon.request_stop("test")
        return daemon, vehicle, good, during, after, await asyncio.wait_for(task, 5)

    daemon, vehicle, good, during, after, code = asyncio.run(main())
    assert code == 0
    f32 = lambda c: np.asarray(c, dtype=np.float32).astype(float)  # noqa: E731
    for c in during[:HOLD_PERIODS]:
        np.testing.assert_array_equal(c, good[-1])  # the last good command, a few periods
    hover = f32(SafeCommand(AIRFRAME, TABLE).hover(()))
    for c in during[HOLD_PERIODS:]:
        np.testing.assert_array_equal(c, hover)     # then the hover law of the failed set
    errors = [e for e in read_events(tmp_path / "events.jsonl") if e["kind"] == "core_error"]
    assert len(errors) == HOLD_PERIODS + 5 and "RuntimeError: boom in the allocator" in errors[0]["error"]
    assert "FTC: control error, safe command" in vehicle.texts()
    assert daemon.summary()["core_errors"] == HOLD_PERIODS + 5
    assert altitude_error(vehicle) < 0.2 and daemon.core.failed == ()


def test_the_hover_law_of_every_fault_set_is_ready_and_in_bounds():
    safe = SafeCommand(AIRFRAME, TABLE)
    healthy = safe.hover(())
    np.testing.assert_allclose(healthy * AIRFRAME.max_thrust_n, TABLE.entry(()).hover_thrust_n)
    for failed in [(1, 2, 3), (1, 2, 3, 4, 5), tuple(range(1, 9))]:
        c = safe.hover(failed)
        assert np.isfinite(c).all() and c.min() >= 0 and c.max() <= 1
        assert all(c[m - 1] == 0 for m in failed)


@pytest.mark.parametrize("kind, failed", [("table", ()), ("table", (2, 4, 6, 8)), ("qp", (1, 2)),
                                          ("best_effort", (1, 2, 3))])
def test_allocators_answer_absurd_and_non_finite_requests_within_bounds(kind, failed):
    # an ATTITUDE with a body rate of 1e10 rad/s made the controller ask for 1e18 N m;
    # daqp failed in the prioritised stages and AllocationError ended the daemon
    alloc = make_allocator(kind, AIRFRAME, failed, table=TABLE)
    with np.errstate(invalid="ignore"):
        for w in ([21.0, -3.3e18, 3.3e18, 6e9], [21.0, 3e75, -3e75, 1.8e38], [np.nan, 0, 0, 0],
                  [60.0, np.inf, 0, 0], [np.inf, -np.inf, np.nan, np.inf], [-1e300, 0, 0, 1e300]):
            c = alloc.allocate(np.array(w))
            assert np.isfinite(c).all() and c.min() >= 0.0 and c.max() <= 1.0, (w, c)
    if not failed:  # far outside the attainable set the answer keeps the request's direction
        c = make_allocator("best_effort", AIRFRAME, (), table=TABLE).allocate(np.array([21.0, -3.3e18, 3.3e18, 0.0]))
        roll, pitch = alloc.wrench_of(c)[1:3]
        assert roll < 0 < pitch and roll == pytest.approx(-pitch, rel=1e-3)


# ------------------------------------------------------------------- the GCS link
def test_gcs_cannot_change_the_vehicle_streams_and_commands_pass_an_allowlist(tmp_path):
    from ftc_link.transport import memory_pair

    gcs_ours, gcs_theirs = memory_pair()
    ground = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def pack(msg) -> bytes:
        buf = msg.pack(ground)
        ground.seq = (ground.seq + 1) % 256
        return buf

    async def main():
        daemon, task, vehicle, clock = await start(tmp_path, DaemonOptions(gcs_profile="lan", gcs_identity="companion"), gcs=gcs_ours)
        vehicle.link.send_nowait(heartbeat(vehicle))
        # MAVProxy's "long SET_MESSAGE_INTERVAL 30 100000" and a MAVSDK-style data stream request
        for packet in (pack(ground.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                       30, 100000, 0, 0, 0, 0, 0)),
                       pack(ground.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 2, 1)),
                       pack(ground.command_long_encode(1, 1, mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                                       101, 1, 0, 0, 0, 0, 0)),
                       pack(ground.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                       0, 21196, 0, 0, 0, 0, 0)),
                       pack(ground.set_actuator_control_target_encode(0, 0, 1, 1, [0.0] * 8)),
                       pack(ground.param_set_encode(1, 1, b"SITL_ATT_HZ", 0.0, 9)),
                       pack(ground.param_request_list_encode(1, 1))):
            await gcs_theirs.send(packet)
        await settle()
        to_vehicle = [m.get_type() for m in drain(vehicle.link)]
        for _ in range(400):  # 2 s of hover, wall time with it
            await vehicle.fly(1)
            await clock.advance(PERIOD_S)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon, to_vehicle, drain(gcs_theirs)

    daemon, to_vehicle, at_gcs = asyncio.run(main())
    assert to_vehicle == ["PARAM_REQUEST_LIST"]  # the only one of those a vehicle gets
    acks = {(m.command, m.result, m.get_srcSystem(), m.get_srcComponent())
            for m in at_gcs if m.get_type() == "COMMAND_ACK"}
    assert acks == {(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED, 1, 1),
                    (mavlink.MAV_CMD_INJECT_FAILURE, mavlink.MAV_RESULT_DENIED, 1, 1),
                    (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_DENIED, 1, 1)}
    # the control loop still ran every period; the GCS gets ATTITUDE at 10 Hz, positions at 2 Hz
    s = daemon.summary()
    assert s["periods"] == 400 and s["missed_periods"] == 0
    n_att = sum(m.get_type() == "ATTITUDE" for m in at_gcs)
    n_pos = sum(m.get_type() == "LOCAL_POSITION_NED" for m in at_gcs)
    assert 19 <= n_att <= 21 and 4 <= n_pos <= 5
    assert (s["gcs_refused"], s["gcs_rate_requests"], s["gcs_to_vehicle"]) == (4, 2, 1)


def test_radio_profile_limits_each_message_kind(tmp_path):
    from ftc_link.transport import memory_pair

    gcs_ours, gcs_theirs = memory_pair()

    async def main():
        daemon, task, vehicle, clock = await start(tmp_path, DaemonOptions(gcs_profile="radio"), gcs=gcs_ours)
        vehicle.link.send_nowait(heartbeat(vehicle))
        for _ in range(400):
            await vehicle.fly(1)
            await clock.advance(PERIOD_S)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon, drain(gcs_theirs)

    daemon, at_gcs = asyncio.run(main())
    kinds = [m.get_type() for m in at_gcs]
    assert 19 <= kinds.count("ATTITUDE") <= 21 and 9 <= kinds.count("LOCAL_POSITION_NED") <= 11
    assert kinds.count("HEARTBEAT") >= 2  # always relayed
    s = daemon.summary()
    assert s["to_gcs_bytes"] / 2.0 < 5000 and s["gcs_rate_limited"] > 0


# ------------------------------------------------------------- arbitrary field values
f32_any = st.one_of(st.floats(width=32), st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 0.0]))
packet_kinds = st.sampled_from(["attitude", "position", "esc"])
stamps_ms = st.one_of(st.integers(0, 2**32 - 1), st.integers(2400, 2600))


@st.composite
def hostile_packet(draw):
    kind = draw(packet_kinds)
    t_ms = draw(stamps_ms)
    if kind == "attitude":
        return kind, t_ms, [draw(f32_any) for _ in range(6)]
    if kind == "position":
        return kind, t_ms, [draw(f32_any) for _ in range(6)]
    return kind, draw(st.one_of(st.integers(0, 2**53), st.integers(2_400_000, 2_600_000))), [draw(st.sampled_from([0, 4, 1, 255]))] + [
        draw(st.integers(-2**31, 2**31 - 1)) for _ in range(4)]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(packets=st.lists(hostile_packet(), min_size=1, max_size=12))
def test_arbitrary_field_values_never_escape_and_commands_stay_in_bounds(tmp_path, packets):
    async def main():
        daemon, task, vehicle, _ = await start(tmp_path)
        vehicle.link.send_nowait(heartbeat(vehicle))
        await vehicle.fly(120)  # airborne from 0.5 s
        v = vehicle.mav
        for kind, t, values in packets:
            if kind == "attitude":
                vehicle.link.send_nowait(v.attitude_encode(t, *values).pack(v))
            elif kind == "position":
                vehicle.link.send_nowait(v.local_position_ned_encode(t, *values).pack(v))
            else:
                vehicle.link.send_nowait(pack_esc_status(v, t / 1e6, values[0], values[1:]))
            await asyncio.sleep(0)
        await settle()
        sent = [np.array(m.controls) for m in drain(vehicle.link) if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
        sent += await vehicle.fly(30)
        assert not task.done()
        daemon.request_stop("test")
        assert await asyncio.wait_for(task, 5) == 0
        return daemon, sent

    daemon, sent = asyncio.run(main())
    for c in sent:
        assert np.isfinite(c).all() and c.min() >= 0.0 and c.max() <= 1.0
    s = daemon.summary()
    assert s["core_errors"] == 0


def test_missed_periods_and_gap_s_stay_true_after_spoofed_input(tmp_path):
    # a spoofed stamp 100 s ahead used to be the clock: missed_periods counted 20000
    # periods and the next telemetry_restored reported a gap of -100 s
    async def main():
        daemon, task, vehicle, clock = await start(tmp_path)  # no HEARTBEAT: either prediction
        await vehicle.fly(500)
        v, t_ms = vehicle.mav, stamp_ms(vehicle.plant.sense().t_s)
        vehicle.link.send_nowait(v.attitude_encode(t_ms + 100_000, 0, 0, 0, 0, 0, 0).pack(v))
        await settle()
        await clock.advance(1.0)  # telemetry lost for 1 s of wall time ...
        assert daemon.telemetry_lost
        vehicle.plant.advance(0.3)  # ... while the vehicle flew 0.3 s on
        await vehicle.fly(100)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon

    daemon = asyncio.run(main())
    back = next(e for e in read_events(tmp_path / "events.jsonl") if e["kind"] == "telemetry_restored")
    # vehicle_gap_s: between the accepted stamps; gap_s: wall time without ATTITUDE
    assert back["vehicle_gap_s"] == pytest.approx(0.305, abs=1e-6) and back["gap_s"] == pytest.approx(1.0)
    s = daemon.summary()
    assert s["missed_periods"] == 0 and s["input_drops"]["quarantined"] == 1 and s["periods"] == 600


def test_relay_rates_count_each_instance_and_requests_never_exceed_the_radio():
    from ftc_service.gcs.link import PROFILES, RateLimiter

    v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    esc = [pack_esc_status(v, 1.0, 0, [1, 2, 3, 4]), pack_esc_status(v, 1.0, 4, [5, 6, 7, 8])]
    att = v.attitude_encode(1, 0, 0, 0, 0, 0, 0).pack(v)
    hb = v.heartbeat_encode(14, 0, 0, 0, 4).pack(v)

    def relayed(limiter, packets, seconds=2.0, hz=200):
        n = 0
        for k in range(int(seconds * hz)):
            n += sum(limiter.admit(p, k / hz) for p in packets)
        return n

    radio = RateLimiter(PROFILES["radio"])
    assert relayed(radio, esc) == 2 * 2 * 2         # 2 Hz of each half over 2 s
    nvf = [v.named_value_float_encode(1, f"FTC_R{i}".encode(), 0.5).pack(v) for i in range(1, 7)]
    assert relayed(radio, nvf) == 6 * 2             # each residual once a second
    assert relayed(RateLimiter(PROFILES["radio"]), [att]) == 20 and relayed(radio, [hb]) == 400
    radio.set_rate(30, 100.0)                      # more than a radio carries: the profile's 10 Hz
    assert relayed(radio, [att]) <= 20
    lan = RateLimiter(PROFILES["lan"])
    assert not lan.active and relayed(lan, [att]) == 400
    lan.set_rate(30, 0.0)
    assert lan.active and relayed(lan, [att]) == 0
    lan.set_rate(30, None)
    assert relayed(lan, [att]) == 400


def test_an_exception_in_an_input_handler_is_reported_and_the_loop_flies_on(tmp_path):
    async def attack(vehicle, t_s):
        def broken(*args):
            raise ValueError("bad position")

        gate = vehicle.daemon.inputs
        real, gate.position = gate.position, broken
        commands = await vehicle.fly(8)  # two positions in these periods
        gate.position = real
        return commands

    async def main():
        daemon, task, vehicle, _ = await start(tmp_path)
        vehicle.daemon = daemon
        vehicle.link.send_nowait(heartbeat(vehicle))
        await vehicle.fly(500)
        during = await attack(vehicle, 0)
        await vehicle.fly(100)
        assert not task.done()
        daemon.request_stop("test")
        return daemon, vehicle, during, await asyncio.wait_for(task, 5)

    daemon, vehicle, during, code = asyncio.run(main())
    assert code == 0 and len(during) == 8
    errors = [e for e in read_events(tmp_path / "events.jsonl") if e["kind"] == "core_error"]
    assert [e["error"] for e in errors] == ["ValueError: bad position"] * 2
    assert altitude_error(vehicle) < 0.2


@pytest.mark.parametrize("autopilot, custom_mode, lockstep", [
    (mavlink.MAV_AUTOPILOT_GENERIC, 1, True), (mavlink.MAV_AUTOPILOT_GENERIC, 0, False),
    (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, False)])  # ArduPilot's mode 1 (ACRO) is no lockstep
def test_the_lockstep_flag_is_read_from_the_sitl_heartbeat_only(tmp_path, autopilot, custom_mode, lockstep):
    async def main():
        daemon, task, vehicle, _ = await start(tmp_path)
        v = vehicle.mav
        vehicle.link.send_nowait(v.heartbeat_encode(mavlink.MAV_TYPE_OCTOROTOR, autopilot, 0, custom_mode, 3).pack(v))
        await vehicle.fly(5)
        for _ in range(2):  # one or two forged HEARTBEATs do not change it
            vehicle.link.send_nowait(v.heartbeat_encode(mavlink.MAV_TYPE_OCTOROTOR, autopilot, 0,
                                                        custom_mode ^ 1, 3).pack(v))
        await vehicle.fly(5)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon

    assert asyncio.run(main()).summary()["vehicle_lockstep"] is lockstep
