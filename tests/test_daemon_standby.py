"""Hot standby and fencing (memory links, manual clock; runtime.standby, sitl.seat): the
standby shadows without commanding, takes over after ``takeover_s`` of the active's
silence with the journal's failed set, and a paused active that wakes is fenced."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from ftc_link.transport import memory_pair
from ftc_service.control.core import CoreConfig, FlightCore
from ftc_service.control.events import read_events
from ftc_service.runtime.clock import ManualClock
from ftc_service.runtime.daemon import Daemon, DaemonOptions
from ftc_service.runtime.standby import MIN_MISSED, Seat, SeatFile
from sitl.seat import ControllerSeat
from test_daemon_loop import AIRFRAME, PERIOD_S, PLAN, TABLE, ScriptedVehicle

pytestmark = pytest.mark.timeout(120)


def test_the_seat_file_gives_each_takeover_a_higher_term_and_fences_the_lower(tmp_path):
    a = Seat(SeatFile(tmp_path / "seat"), False, 0.2)
    b = Seat(SeatFile(tmp_path / "seat"), True, 0.2)
    assert b.poll(0) is None  # a standby at term 0 waits takeover_s from its first poll
    assert a.poll(1) == "took_over" and a.term == 1
    assert b.poll(int(0.1e9)) is None and not b.commanding          # the active is heard
    assert a.poll(int(0.1e9)) is None                               # its beat
    assert b.poll(int(0.35e9)) is None          # 0.25 s silent, but no telemetry meanwhile
    for k in range(1, 10):                      # ATTITUDEs the holder does not answer
        assert b.poll(int(0.35e9) + k * 5_000_000) is None
    assert b.poll(int(0.4e9)) == "took_over" and b.term == 2  # the 11th
    assert a.poll(int(0.41e9)) == "fenced" and not a.commanding     # woken: a higher term holds


async def _feed(vehicle: ScriptedVehicle, links, periods: int, commanding) -> list:
    """The vehicle sends each frame to every daemon's link and flies the commanding one's command."""
    sent = []
    for _ in range(periods):
        frame = vehicle.frame()
        for link in links:
            await link.send(frame)
        c = None
        while c is None:
            msg = await asyncio.wait_for(commanding.recv(), 5.0)
            sent.append(msg)
            if msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
                c = np.array(msg.controls)
        vehicle.plant.set_command(c)
        vehicle.plant.advance(PERIOD_S)
        vehicle.k += 1
    return sent


def test_a_standby_takes_over_with_the_failed_set_and_a_woken_active_is_fenced(tmp_path):
    async def main():
        clock = ManualClock()
        links = {}
        daemons = {}
        for name, standby in (("active", False), ("standby", True)):
            ours, theirs = memory_pair()
            links[name] = theirs
            daemons[name] = Daemon(FlightCore(AIRFRAME, TABLE, CoreConfig(), PLAN), ours,
                                   DaemonOptions(fencing=True, standby=standby), clock=clock,
                                   log_dir=tmp_path / name, state_dir=tmp_path / "state", log=lambda line: None)
        tasks = [asyncio.create_task(d.run()) for d in daemons.values()]
        await asyncio.sleep(0)
        vehicle = ScriptedVehicle(links["active"])
        vehicle.plant.schedule_fault(3.0, 6, "off")
        await _feed(vehicle, [links["active"], links["standby"]], 900, links["active"])  # 4.5 s, 6 isolated
        assert daemons["active"].journal.writer.flush()
        shadow = [m for m in drain(links["standby"]) if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
        assert shadow == []  # the standby commanded nothing
        time.sleep(0.25)  # the active is silent (as if killed): longer than takeover_s
        for _ in range(MIN_MISSED):  # telemetry the active does not answer; the vehicle holds its command
            await links["standby"].send(vehicle.frame())
            await asyncio.sleep(0.001)
            vehicle.plant.advance(PERIOD_S)
            vehicle.k += 1
        sent = await _feed(vehicle, [links["standby"]], 300, links["standby"])
        claims = [m for m in sent if m.get_type() == "COMMAND_LONG" and m.command == 31010]
        assert claims and claims[0].param1 == 2.0
        # the active wakes (its clock gate adopts the new time base after 10 samples): it
        # must not command; the frames fly on the standby's commands
        await clock.advance(330 * PERIOD_S)  # its wall clock ran on while it was paused
        await _feed(vehicle, [links["active"], links["standby"]], 20, links["standby"])
        await asyncio.sleep(0.05)
        woken = [m for m in drain(links["active"]) if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
        for d in daemons.values():
            d.request_stop("test")
        await asyncio.gather(*tasks)
        return daemons, vehicle, woken

    daemons, vehicle, woken = asyncio.run(main())
    assert woken == []
    standby = read_events(tmp_path / "standby" / "events.jsonl")
    (took,) = [e for e in standby if e["kind"] == "took_over"]
    assert took["term"] == 2 and took["silent_s"] >= 0.2
    (resumed,) = [e for e in standby if e["kind"] == "resumed"]
    assert resumed["failed"] == [6] and daemons["standby"].core.failed == (6,)
    active = read_events(tmp_path / "active" / "events.jsonl")
    assert [e["seat_term"] for e in active if e["kind"] == "fenced"] == [2]
    assert abs(-vehicle.plant.sense().pos_ned_m[2] - PLAN.altitude_m) < 0.1 and not vehicle.plant.crashed


def drain(link) -> list:
    out = []
    while (m := link.recv_nowait()) is not None:
        out.append(m)
    return out


def test_the_sitl_seat_refuses_a_lower_term_and_other_addresses_while_a_term_holds():
    class Plant:
        def set_command(self, c):
            self.c = list(c)

    counters = {"motor_commands": 0, "motor_commands_refused": 0}
    records, told = [], []
    seat = ControllerSeat(Plant(), counters, records.append, lambda line: None,
                          command_timeout_s=0.5, peer_timeout_s=5.0)
    seat.tell = lambda text, addr: told.append((text, addr))
    old, new = ("127.0.0.1", 1000), ("127.0.0.1", 2000)
    assert seat.claim((1, 191), 1, 0.0, old) and seat.command([0.5] * 8, 0.0, (1, 191), old)
    assert seat.claim((1, 191), 2, 0.3, new)                    # the standby, a higher term: at once
    assert not seat.claim((1, 191), 2, 0.31, old)               # not higher: refused
    assert seat.command([0.5] * 8, 0.31, (1, 191), new)
    assert not seat.command([0.1] * 8, 1.0, (1, 191), old)      # the woken active: fenced
    assert counters["motor_commands_fenced"] == 1 and told == [("FTC seat: refused, term 2 holds the seat", old)]
    assert [r["kind"] for r in records] == ["seat_taken", "seat_taken", "seat_claim_refused", "seat_fenced"]


def test_a_claim_the_vehicle_refuses_fences_the_daemon_and_it_says_so(tmp_path):
    """A split brain without a shared seat file: the vehicle's COMMAND_ACK denied is enough."""
    from pymavlink.dialects.v20 import common as mavlink

    async def main():
        ours, theirs = memory_pair()
        d = Daemon(FlightCore(AIRFRAME, TABLE, CoreConfig(), PLAN), ours, DaemonOptions(fencing=True),
                   clock=ManualClock(), log_dir=tmp_path, log=lambda line: None)
        task = asyncio.create_task(d.run())
        await asyncio.sleep(0)
        vehicle = ScriptedVehicle(theirs)
        sent = await _feed(vehicle, [theirs], 20, theirs)
        assert {m.param1 for m in sent if m.get_type() == "COMMAND_LONG" and m.command == 31010} == {1.0}
        await theirs.send(vehicle.mav.command_ack_encode(31010, mavlink.MAV_RESULT_DENIED).pack(vehicle.mav))
        for _ in range(5):
            await theirs.send(vehicle.frame())
            await asyncio.sleep(0.01)
        after = drain(theirs)
        d.request_stop("test")
        await task
        return after

    after = asyncio.run(main())
    assert [m for m in after if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"] == []  # none after the refusal
    assert any("the vehicle refused term 1" in m.text for m in after if m.get_type() == "STATUSTEXT")
    (fenced,) = [e for e in read_events(tmp_path / "events.jsonl") if e["kind"] == "fenced"]
    assert fenced["by"] == "vehicle" and fenced["term"] == 1
