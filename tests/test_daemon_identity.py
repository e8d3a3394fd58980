"""The vehicle link takes only the configured vehicle's (system, component) and, unsigned,
its address, in MAVLink 2.

A second component of the vehicle's own system (same system id, another component id:
2, 154) sending telemetry is counted foreign (``vehicle_foreign``) and dropped: its
ATTITUDE is not flown on (no command answers it, the vehicle clock does not move), its
position and ESC samples never reach the core. On a signed link the same holds for a
component that signs with the link's key: the signature says the sender holds the key,
not which component it is. Unsigned, the vehicle's own ids from another source address
and MAVLink 1 frames are foreign too (``vehicle_foreign_by_reason``); the address lock
moves only after the locked address was silent. Memory transport (each end has an
address), manual wall clock, the SITL plant as the vehicle.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from ftc_link.signing import passphrase_key
from ftc_link.transport import memory_pair
from ftc_service.runtime.clock import ManualClock
from ftc_service.runtime.daemon import Daemon, DaemonOptions
from sitl.esc_status import pack_esc_status
from test_daemon_loop import ScriptedVehicle, drain, new_core

pytestmark = pytest.mark.timeout(120)

KEY = passphrase_key("identity")


def second_component_burst(vehicle: ScriptedVehicle, component: int, mavlink1: bool = False) -> list[bytes]:
    """ATTITUDE (stamped one period on, so the clock would accept it), LOCAL_POSITION_NED
    (10 m off) and both ESC_STATUS halves, from ``(1, component)``; MAVLink 1: no ESC_STATUS
    (its id does not fit MAVLink 1)."""
    other = mavlink.MAVLink(None, srcSystem=1, srcComponent=component)
    t_ms = round(vehicle.plant.sense().t_s * 1e3) + 5
    position = other.local_position_ned_encode(t_ms, 10.0, 10.0, -10.0, 0, 0, 0).pack(other, mavlink1)
    attitude = other.attitude_encode(t_ms, 0.5, -0.5, 1.0, 3.0, 3.0, 3.0).pack(other, mavlink1)
    if mavlink1:
        return [position, attitude]
    return [position, pack_esc_status(other, t_ms / 1e3, 0, [0, 0, 0, 0]),
            pack_esc_status(other, t_ms / 1e3, 4, [0, 0, 0, 0]), attitude]


async def attack_in_flight(daemon: Daemon, vehicle: ScriptedVehicle, theirs, packets: list[bytes],
                           send) -> None:
    """Fly 150 periods, send ``packets`` (by ``send``), check none was flown, fly 50 more."""
    await vehicle.fly(150)  # airborne: take-off at 0.5 s
    periods, pos = daemon.stats.periods, daemon.core.position
    t_before = daemon.summary()["vehicle_time_s"]
    for packet in packets:
        await send(packet)
    for _ in range(5):
        await asyncio.sleep(0)
    answered = [m for m in drain(theirs) if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
    assert not answered, "a foreign ATTITUDE was flown on"
    assert daemon.stats.periods == periods and daemon.core.position is pos
    assert daemon.summary()["vehicle_time_s"] == t_before
    await vehicle.fly(50)  # the vehicle's own stream flies on, none of it stale


def run_attack(tmp_path, key: bytes | None, component: int = 2, how: str = "component") -> tuple[Daemon, dict]:
    """The daemon flying the plant; one burst from another component, another address or
    in MAVLink 1 (``how``) while airborne."""
    async def main():
        ours, theirs = memory_pair(key)
        daemon = Daemon(new_core(), ours, DaemonOptions(), clock=ManualClock(), log_dir=tmp_path,
                        log=lambda line: None)
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(0)
        await asyncio.wait_for(theirs.recv(), 5.0)  # the first HEARTBEAT
        vehicle = ScriptedVehicle(theirs)
        packets = second_component_burst(vehicle, 1 if how != "component" else component, how == "mavlink1")

        async def send(packet: bytes) -> None:
            if how == "address":  # the vehicle's own ids, from a neighbour's port
                ours.feed(packet, ("127.0.0.1", 40000))
            else:
                await theirs.send(packet)  # signed with the link's key on a signed link
        await attack_in_flight(daemon, vehicle, theirs, packets, send)
        daemon.request_stop("test")
        assert await asyncio.wait_for(task, 5) == 0
        return daemon, daemon.summary()

    return asyncio.run(main())


def assert_flew_on_untouched(daemon: Daemon, s: dict) -> None:
    assert s["periods"] == 200 and s["vehicle_stale"] == 0 and s["missed_periods"] == 0
    assert s["vehicle_bad_signature"] == 0 and s["vehicle_unsigned"] == 0 and s["vehicle_replayed"] == 0
    assert daemon.core.failed == () and s["input_drops"] == {k: 0 for k in s["input_drops"]}
    assert np.isfinite(daemon.core.position.pos_ned_m).all()
    assert abs(daemon.core.position.pos_ned_m[0]) < 1.0  # not the forged 10 m north


@pytest.mark.parametrize("component", [2, 154])
@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_a_second_component_of_the_vehicle_s_system_is_foreign_and_not_flown_on(tmp_path, signed, component):
    daemon, s = run_attack(tmp_path, KEY if signed else None, component)
    assert s["vehicle_signed"] is signed
    assert s["vehicle_foreign"] == 4  # position, two ESC halves, ATTITUDE
    assert s["vehicle_foreign_by_reason"]["component"] == 4
    assert_flew_on_untouched(daemon, s)


def test_the_vehicle_s_ids_from_another_address_on_an_unsigned_link_are_foreign(tmp_path):
    daemon, s = run_attack(tmp_path, None, how="address")
    assert s["vehicle_foreign"] == 4 and s["vehicle_foreign_by_reason"]["address"] == 4
    assert s["vehicle_address_relocks"] == 0 and daemon.link.lock.address == ("memory", 2)
    assert_flew_on_untouched(daemon, s)


def test_mavlink_1_with_the_vehicle_s_ids_on_an_unsigned_link_is_foreign(tmp_path):
    daemon, s = run_attack(tmp_path, None, how="mavlink1")
    assert s["vehicle_foreign"] == 2 and s["vehicle_foreign_by_reason"]["mavlink1"] == 2
    assert_flew_on_untouched(daemon, s)


def test_the_address_lock_moves_only_after_the_locked_address_was_silent(tmp_path):
    """A vehicle restarted from a new port is taken once the old one has been silent for
    the relock time (shortened here); before that the new port is foreign."""

    async def main():
        ours, theirs = memory_pair()
        daemon = Daemon(new_core(), ours, DaemonOptions(), clock=ManualClock(), log_dir=tmp_path,
                        log=lambda line: None)
        daemon.link.lock.relock_ns = 50_000_000  # 0.05 s instead of RELOCK_SILENCE_S
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(0)
        await asyncio.wait_for(theirs.recv(), 5.0)
        vehicle = ScriptedVehicle(theirs)
        await vehicle.fly(20)
        theirs.address = ("memory", 3)  # the vehicle's next frame comes from a new port at once
        await theirs.send(vehicle.frame())
        for _ in range(5):
            await asyncio.sleep(0)
        foreign_at_once = daemon.summary()["vehicle_foreign_by_reason"]["address"]
        drain(theirs)
        await asyncio.sleep(0.08)  # the old port silent longer than the relock time
        await vehicle.fly(20)
        daemon.request_stop("test")
        assert await asyncio.wait_for(task, 5) == 0
        return daemon, foreign_at_once

    daemon, foreign_at_once = asyncio.run(main())
    s = daemon.summary()
    assert foreign_at_once >= 1  # the first frame from the new port, before the old was silent
    assert s["vehicle_address_relocks"] == 1 and daemon.link.lock.address == ("memory", 3)
    assert s["periods"] == 40


def test_unsigned_heartbeats_on_a_signed_link_do_not_move_the_lockstep_flag(tmp_path):
    """An unsigned HEARTBEAT with the vehicle's ids is passed on for display only: a run of
    them claiming realtime must not switch the clock's prediction (LOCKSTEP_VOTES)."""

    async def main():
        ours, theirs = memory_pair(KEY)
        daemon = Daemon(new_core(), ours, DaemonOptions(), clock=ManualClock(), log_dir=tmp_path,
                        log=lambda line: None)
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(0)
        await asyncio.wait_for(theirs.recv(), 5.0)
        vehicle = ScriptedVehicle(theirs)
        genuine = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        lockstep_hb = genuine.heartbeat_encode(mavlink.MAV_TYPE_OCTOROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 1, 0)
        await theirs.send(lockstep_hb.pack(genuine))  # signed by the link: the vehicle, in lockstep
        await vehicle.fly(20)
        assert daemon.link.streams.clock.lockstep is True
        forger = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        for _ in range(10):  # unsigned, realtime (custom_mode bit 0 clear), from the vehicle's port
            hb = forger.heartbeat_encode(mavlink.MAV_TYPE_OCTOROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 0)
            ours.feed(hb.pack(forger), theirs.address)
        for _ in range(5):
            await asyncio.sleep(0)
        await vehicle.fly(20)
        daemon.request_stop("test")
        assert await asyncio.wait_for(task, 5) == 0
        return daemon

    daemon = asyncio.run(main())
    assert daemon.link.streams.clock.lockstep is True
    s = daemon.summary()
    assert s["periods"] == 40 and s["vehicle_stale"] == 0
