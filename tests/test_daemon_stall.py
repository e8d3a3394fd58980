"""A stalled daemon: what queued meanwhile is no evidence of a fault (in process, deterministic plant).

The vehicle (the SITL plant behind a memory link, as in test_daemon_loop.py) flies on
through the stall with the last command it got, and its frames queue up in the link;
the daemon's process does not run (a blocking sleep). Then the daemon reads the whole
backlog at once, as after SIGCONT. Before the fix the core stepped on every queued
frame, pairing old samples with commands the vehicle never applied at their times: a
0.1 s stall isolated five healthy motors by rpm, 0.2 s crashed the vehicle.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from ftc_service.runtime.clock import ManualClock
from ftc_service.control.core import CoreConfig, FlightCore
from ftc_service.control.events import read_events
from ftc_service.control.telemetry import AttitudeSample, EscSample, PositionSample
from test_daemon_loop import AIRFRAME, PERIOD_S, PLAN, TABLE, ScriptedVehicle, drain, start

pytestmark = pytest.mark.timeout(120)


async def stall(vehicle: ScriptedVehicle, stall_s: float, clock: ManualClock) -> list:
    """The vehicle flies ``stall_s`` on its last command while the daemon does not run; then
    the daemon reads the backlog. Returns the commands it sent for the backlog; the wall
    time the daemon stood still is left in ``vehicle.paused_s``. The daemon's wall clock
    (a ManualClock) moves on by as much, waking nobody: its tasks did not run either."""
    t0 = time.monotonic()
    for _ in range(round(stall_s / PERIOD_S)):
        vehicle.link.send_nowait(vehicle.frame())
        vehicle.plant.advance(PERIOD_S)
        vehicle.k += 1
    time.sleep(stall_s)  # the daemon's process stands still (its loop cannot run)
    vehicle.paused_s = time.monotonic() - t0
    clock._now_s += vehicle.paused_s
    for _ in range(5):
        await asyncio.sleep(0)
    await asyncio.sleep(0.01)  # longer than the catch-up's quiet time
    sent = [m for m in drain(vehicle.link) if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
    if sent:  # they all arrive at once: the vehicle applies the last
        vehicle.plant.set_command(np.array(sent[-1].controls))
    return sent


@pytest.mark.parametrize("use_esc,stall_s", [(True, 0.1), (True, 0.3), (False, 0.2), (True, 0.6)])
def test_a_stall_in_hover_isolates_nothing_and_a_fault_right_after_it_is_isolated(tmp_path, use_esc, stall_s):
    async def main():
        core = FlightCore(AIRFRAME, TABLE, CoreConfig(use_esc=use_esc), PLAN)
        daemon, task, vehicle, clock = await start(tmp_path, core=core)
        await vehicle.fly(800)  # 4 s: take-off at 0.5 s, above 0.3 m (observer armed) since ~1.6 s
        t_stall = vehicle.plant.t_s
        sent = await stall(vehicle, stall_s, clock)
        t_fault = vehicle.plant.t_s + 0.05
        vehicle.plant.schedule_fault(t_fault, 3, "off")
        await vehicle.fly(200)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon, vehicle, sent, t_stall, t_fault

    daemon, vehicle, sent, t_stall, t_fault = asyncio.run(main())
    assert not vehicle.plant.crashed
    assert len(sent) == 1  # one command, for the newest queued frame; none for the stale ones
    events = [e for e in read_events(tmp_path / "events.jsonl") if e["kind"] != "stopped"]
    before = [e for e in events if e["t_s"] < t_fault]
    assert not [e for e in before if e["kind"] in ("fault_detected", "fault_isolated")], before
    # (a stall of this shared machine may add a one-frame overrun: the test flies lockstep)
    (overrun,) = [e for e in events if e["kind"] == "loop_overrun" and e["periods_queued"] > 1]
    assert overrun["cause"] == "daemon_paused"
    assert vehicle.paused_s - 0.01 <= overrun["stall_s"] < vehicle.paused_s + 0.05
    assert overrun["periods_queued"] == round(stall_s / PERIOD_S)
    assert overrun["t_s"] == pytest.approx(t_stall + stall_s - PERIOD_S)  # the newest queued frame
    iso = [e for e in events if e["kind"] == "fault_isolated"]
    assert [e["motor"] for e in iso] == [3]
    lost = [e for e in events if e["kind"] == "telemetry_lost"]
    if stall_s > daemon.options.telemetry_timeout_s:
        # longer than the timeout: control was lost that long, and the daemon says why
        assert [e["cause"] for e in lost] == ["daemon_paused"] and lost[0]["silent_s"] >= stall_s
        (back,) = [e for e in events if e["kind"] == "telemetry_restored"]
        assert back["gap_s"] >= stall_s and back["cause"] == "daemon_paused"
        assert iso[0]["t_s"] - t_fault < 0.1 and iso[0]["source"] == "esc"
    else:
        assert lost == []
        assert iso[0]["t_s"] - t_fault < 0.15
    s = daemon.summary()
    assert s["loop_overruns"] >= 1 and s["longest_stall_s"] >= stall_s and s["backlog_dropped"] > 0


def test_one_late_frame_in_lockstep_is_a_stall_but_not_a_gap(tmp_path):
    """A lockstep vehicle waits for the command: after a stall only one frame is queued.
    It is reported, then stepped at once with the detectors untouched (so a lockstep run
    stays deterministic whatever the host does)."""
    async def main():
        daemon, task, vehicle, _ = await start(tmp_path)
        await vehicle.fly(400)
        await vehicle.link.send(vehicle.frame())
        time.sleep(0.05)
        command = await vehicle.command()  # the quiet timer releases the one held frame
        vehicle.plant.set_command(command)
        vehicle.plant.advance(PERIOD_S)
        vehicle.k += 1
        commands = await vehicle.fly(50)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon, vehicle, [command, *commands]

    daemon, vehicle, commands = asyncio.run(main())
    (overrun,) = [e for e in read_events(tmp_path / "events.jsonl") if e["kind"] == "loop_overrun"
                  and e["t_s"] == pytest.approx(2.0)]
    assert overrun["periods_queued"] == 1 and overrun["stall_s"] >= 0.05
    assert daemon.stats.realigned == 0
    # the same commands as a core that never saw the stall
    twin = FlightCore(AIRFRAME, TABLE, CoreConfig(), PLAN)
    got = []
    for inputs in vehicle.samples:
        for sample in inputs:
            {AttitudeSample: twin.on_attitude, PositionSample: twin.on_position,
             EscSample: twin.on_esc}[type(sample)](sample)
        got.append(twin.step(inputs[-1].t_s).controls.astype(np.float32).astype(float))
    np.testing.assert_array_equal(np.array(commands), np.array(got[400:]))


@pytest.mark.parametrize("use_esc", [True, False])
def test_a_burst_from_a_stalled_vehicle_isolates_nothing_and_a_fault_after_it_is_isolated(tmp_path, use_esc):
    """The vehicle stalled 85 ms, then sent the frames it flew on the old command all at
    once (seen with a flooded SITL: a healthy motor was isolated by rpm). The daemon is on
    time (no stall of its own): it answers each frame, the core re-baselines through the
    burst and once after it."""
    async def main():
        core = FlightCore(AIRFRAME, TABLE, CoreConfig(use_esc=use_esc), PLAN)
        daemon, task, vehicle, clock = await start(tmp_path, core=core)
        await vehicle.fly(800)
        frames = []
        for _ in range(17):
            frames.append(vehicle.frame())
            vehicle.plant.advance(PERIOD_S)
            vehicle.k += 1
        clock._now_s += 17 * PERIOD_S  # the wall time the vehicle's stall took (no task was due)
        for frame in frames:
            vehicle.link.send_nowait(frame)
        await asyncio.sleep(0.01)
        sent = [m for m in drain(vehicle.link) if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
        vehicle.plant.set_command(np.array(sent[-1].controls))
        t_fault = vehicle.plant.t_s + 0.05
        vehicle.plant.schedule_fault(t_fault, 3, "off")
        await vehicle.fly(200)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon, vehicle, sent, t_fault

    daemon, vehicle, sent, t_fault = asyncio.run(main())
    assert sent and not vehicle.plant.crashed
    events = read_events(tmp_path / "events.jsonl")
    assert not [e for e in events if e["kind"] in ("fault_detected", "fault_isolated") and e["t_s"] < t_fault]
    iso = [e for e in events if e["kind"] == "fault_isolated"]
    assert [e["motor"] for e in iso] == [3] and iso[0]["t_s"] - t_fault < 0.15
    if daemon.stats.loop_overruns == 0:  # (a stall of this shared machine makes it a catch-up)
        assert len(sent) == 17
        assert daemon.stats.realigned >= 8  # from the burst's second or third frame on (timing)


def test_a_pause_longer_than_the_timeout_is_the_daemon_s_not_the_vehicle_s(tmp_path):
    """The whole daemon stood still for 0.6 s (> telemetry_timeout_s 0.5) while the vehicle
    kept sending. Its watchdog may wake first, late, with the last ATTITUDE 0.6 s old: that
    is its own pause, not the vehicle's silence. The loss is reported once, as
    daemon_paused, with its true length."""
    async def main():
        daemon, task, vehicle, clock = await start(tmp_path)
        await vehicle.fly(800)
        clock._now_s += 0.6           # wall time moved on while nothing ran ...
        await clock.advance(0.0)      # ... and the watchdog, overdue, runs first
        assert not daemon.telemetry_lost
        await stall(vehicle, 0.6, clock)  # then the loop reads what the vehicle sent meanwhile
        await vehicle.fly(100)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return vehicle

    vehicle = asyncio.run(main())
    events = read_events(tmp_path / "events.jsonl")
    lost = [e for e in events if e["kind"] == "telemetry_lost"]
    assert [e["cause"] for e in lost] == ["daemon_paused"] and lost[0]["silent_s"] >= 0.6
    (back,) = [e for e in events if e["kind"] == "telemetry_restored"]
    assert back["gap_s"] >= 0.6 and back["cause"] == "daemon_paused"
    assert not [e for e in events if e["kind"] in ("fault_detected", "fault_isolated")]
    assert not vehicle.plant.crashed


@pytest.mark.parametrize("use_esc", [True, False])
def test_a_telemetry_gap_shorter_than_the_timeout_re_baselines_the_core(tmp_path, use_esc):
    """0.3 s of the vehicle's frames lost on the link (the plant flies on with the last
    command), under the telemetry timeout: the next ATTITUDE is 0.3 s after the last one.
    The jump re-baselines the core instead of isolating a healthy motor."""
    async def main():
        core = FlightCore(AIRFRAME, TABLE, CoreConfig(use_esc=use_esc), PLAN)
        daemon, task, vehicle, clock = await start(tmp_path, core=core)
        await vehicle.fly(800)
        for _ in range(60):
            vehicle.frame()  # never delivered
            vehicle.plant.advance(PERIOD_S)
            vehicle.k += 1
        clock._now_s += 60 * PERIOD_S  # the wall time that passed meanwhile (no task was due)
        await vehicle.fly(200)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon, vehicle

    daemon, vehicle = asyncio.run(main())
    events = read_events(tmp_path / "events.jsonl")
    assert not [e for e in events if e["kind"] in ("fault_detected", "fault_isolated", "telemetry_lost")]
    assert daemon.stats.realigned >= 1 and daemon.stats.missed_periods == 60
    assert not vehicle.plant.crashed
