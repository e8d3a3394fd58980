"""A restart on the ground keeps the journal's failed set (same vehicle boot), and holds
the take-off on a set the table does not call ``controllable`` unless
``allow_degraded_takeoff`` (memory link, manual clock)."""

from __future__ import annotations

import asyncio
import json

import pytest

from ftc_link.transport import memory_pair
from ftc_service.control.controller import FlightPlan
from ftc_service.control.core import CoreConfig, FlightCore
from ftc_service.control.events import read_events
from ftc_service.runtime.clock import ManualClock
from ftc_service.runtime.daemon import Daemon, DaemonOptions
from ftc_service.runtime.journal import JOURNAL_FORMAT, JOURNAL_VERSION
from test_daemon_loop import AIRFRAME, PLAN, TABLE, ScriptedVehicle

pytestmark = pytest.mark.timeout(120)


def landed_journal(path, clock, failed, vehicle_time_s=0.0, age_s=600.0):
    """What a daemon that landed with ``failed`` left, ``age_s`` of wall time ago."""
    core = FlightCore(AIRFRAME, TABLE, CoreConfig(), PLAN)
    doc = {**core.flight_state(), "failed": list(failed), "phase": "landed", "mode": "landed",
           "origin_ned_m": [0.0, 0.0, -0.02], "vehicle_time_s": vehicle_time_s,
           "wall_time_s": clock.time_usec() / 1e6 - age_s}
    path.write_text(json.dumps({"format": JOURNAL_FORMAT, "version": JOURNAL_VERSION, **doc}))


async def fly_after_restart(tmp_path, failed, periods=600, options=None, vehicle_time_s=0.0):
    clock = ManualClock()
    landed_journal(tmp_path / "state.json", clock, failed, vehicle_time_s)
    ours, theirs = memory_pair()
    daemon = Daemon(FlightCore(AIRFRAME, TABLE, CoreConfig(), PLAN), ours, options or DaemonOptions(),
                    clock=clock, log_dir=tmp_path, log=lambda line: None)
    task = asyncio.create_task(daemon.run())
    await asyncio.sleep(0)
    vehicle = ScriptedVehicle(theirs)
    for m in failed:  # the rotors are as dead as the journal says
        vehicle.plant.schedule_fault(0.0, m, "off")
    await asyncio.wait_for(theirs.recv(), 5.0)
    await vehicle.fly(periods)  # 3 s: the plan takes off at 0.5 s
    daemon.request_stop("test")
    await asyncio.wait_for(task, 5)
    return daemon, vehicle, read_events(tmp_path / "events.jsonl")


def test_a_restart_after_a_touchdown_keeps_the_failed_set_and_flies_on_it(tmp_path):
    daemon, vehicle, events = asyncio.run(fly_after_restart(tmp_path, [6]))
    (start,) = [e for e in events if e["kind"] == "fresh_start"]
    assert start["failed"] == [6] and start["failed_kept"] == [6] and start["table_status"] == "controllable"
    assert "takeoff_hold" not in start
    assert daemon.core.failed == (6,) and daemon.core.controller.phase in ("takeoff", "hover")
    assert not [e for e in events if e["kind"] in ("fault_detected", "fault_isolated")]  # known, not found again
    assert -vehicle.plant.sense().pos_ned_m[2] > 0.5 and not vehicle.plant.crashed


def test_a_kept_set_that_is_not_controllable_holds_the_take_off(tmp_path):
    daemon, vehicle, events = asyncio.run(fly_after_restart(tmp_path, [3, 6]))
    (start,) = [e for e in events if e["kind"] == "fresh_start"]
    assert start["failed_kept"] == [3, 6] and start["table_status"] == "yaw_sacrificed"
    assert "--allow-degraded-takeoff" in start["takeoff_hold"]
    assert daemon.core.controller.phase == "ground" and -vehicle.plant.sense().pos_ned_m[2] < 0.05
    assert any("take-off held" in t for t in vehicle.texts())
    with pytest.raises(Exception, match="take-off refused: motors \\[3, 6\\] failed"):
        daemon.core.controller.takeoff(10.0, 1.0)  # a ground station's take-off too


def test_allow_degraded_takeoff_flies_a_kept_set_that_is_not_controllable(tmp_path):
    daemon, vehicle, events = asyncio.run(fly_after_restart(
        tmp_path, [3, 6], options=DaemonOptions(allow_degraded_takeoff=True)))
    (start,) = [e for e in events if e["kind"] == "fresh_start"]
    assert start["failed_kept"] == [3, 6] and "takeoff_hold" not in start
    assert daemon.core.controller.phase in ("takeoff", "hover")


def test_a_vehicle_that_restarted_forgets_the_failed_set_and_says_so(tmp_path):
    daemon, _, events = asyncio.run(fly_after_restart(tmp_path, [6], periods=50, vehicle_time_s=40.0))
    (start,) = [e for e in events if e["kind"] == "fresh_start"]
    assert start["failed_forgotten"] == [6] and start["why"] == "the vehicle restarted"
    assert start["failed"] == []


def test_the_setting_and_the_flag(tmp_path):
    from ftc_service.runtime.config import load_settings

    assert load_settings().allow_degraded_takeoff is False
    assert DaemonOptions.from_settings(load_settings(allow_degraded_takeoff=True)).allow_degraded_takeoff
    assert FlightPlan().takeoff_s > 0  # the shipped plan takes off by itself: the hold matters
