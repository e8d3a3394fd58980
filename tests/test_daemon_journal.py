"""The flight-state journal (state.json): round trip, atomic replace, refusals, and a
restarted daemon (memory link) that resumes or starts fresh and says why."""

from __future__ import annotations

import asyncio
import json
import os

import pytest

from ftc_service.runtime.clock import ManualClock
from ftc_service.control.core import CoreConfig, FlightCore
from ftc_service.runtime.daemon import Daemon, DaemonOptions
from ftc_service.control.events import read_events
from ftc_service.runtime.journal import JOURNAL_FORMAT, JOURNAL_VERSION, JournalWriter, read_journal, write_atomic
from ftc_link.transport import memory_pair
from test_daemon_loop import AIRFRAME, PLAN, TABLE, ScriptedVehicle

pytestmark = pytest.mark.timeout(120)
NOW = 1_800_000_000.0


def state(**over):
    core = FlightCore(AIRFRAME, TABLE, CoreConfig(), PLAN)
    return {**core.flight_state(), "vehicle_time_s": 12.5, "wall_time_s": NOW, **over}


def write(path, doc):
    path.write_text(json.dumps({"format": JOURNAL_FORMAT, "version": JOURNAL_VERSION, **doc}))  # doc may override


def test_the_writer_round_trips_the_newest_snapshot_atomically(tmp_path):
    path = tmp_path / "state.json"
    writer = JournalWriter(path)
    for k in range(50):  # faster than the disk: coalesced, the newest wins
        writer.offer(state(failed=[6], phase="hover", origin_ned_m=[0.0, 0.0, -0.02], vehicle_time_s=float(k)))
    assert writer.flush()
    writer.close()
    read = read_journal(path, AIRFRAME.name, 5.0, now_wall_s=NOW + 1.0, n_motors=AIRFRAME.n_motors)
    assert read.reason is None and read.age_s == pytest.approx(1.0)
    assert read.state["failed"] == [6] and read.state["vehicle_time_s"] == 49.0
    assert 1 <= writer.writes <= 50 and writer.errors == 0
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]  # no temporary file left


def test_an_interrupted_write_leaves_the_old_journal_whole(tmp_path, monkeypatch):
    path = tmp_path / "state.json"
    write_atomic(path, '{"old": 1}')

    def crash(*args):  # the process dies between writing the temporary file and the rename
        raise OSError(5, "killed")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError):
        write_atomic(path, '{"new": 2}')
    assert json.loads(path.read_text()) == {"old": 1}


def test_a_write_error_is_counted_not_raised(tmp_path):
    writer = JournalWriter(tmp_path / "missing-dir" / "state.json")
    writer.offer(state())
    writer.close()
    assert writer.writes == 0 and writer.errors == 1 and writer.last_error


@pytest.mark.parametrize("content, reason", [
    (None, "no journal"),
    ("{not json", "journal corrupt"),
    ('{"format": "x"}', "not an octo-ftc flight-state journal"),
    ({"version": 99}, "journal version 99"),
    ({"airframe": "coax_octo_interference"}, "journal of airframe 'coax_octo_interference'"),
    ({"failed": [6, 9]}, "journal field failed"),
    ({"failed": [6], "stuck_rad_s": {"3": 500.0}}, "journal field stuck_rad_s"),
    ({"phase": "cruise"}, "journal phase or control_mode unknown"),
    ({"integral": [0, "x", 0]}, "journal field integral"),
    ({"wall_time_s": NOW - 6.0}, "journal too old (6.0 s > resume_window_s 5 s)"),
    ({"wall_time_s": NOW + 60.0}, "journal written 60.0 s in the future"),
])
def test_a_stale_corrupt_or_foreign_journal_is_refused_with_a_reason(tmp_path, content, reason):
    path = tmp_path / "state.json"
    if isinstance(content, dict):
        write(path, {**state(), **content})
    elif content is not None:
        path.write_text(content)
    read = read_journal(path, AIRFRAME.name, 5.0, now_wall_s=NOW, n_motors=AIRFRAME.n_motors)
    assert read.state is None and read.reason.startswith(reason), read.reason


async def restart(tmp_path, fly_first: int, journal_age_s: float = 0.0, options=None, before_second=None):
    """One daemon flies ``fly_first`` periods and is dropped without a shutdown (as by kill -9);
    a second one starts on the same log directory, ``journal_age_s`` later, against the
    same vehicle."""
    clock = ManualClock()
    ours, theirs = memory_pair()
    first = Daemon(FlightCore(AIRFRAME, TABLE, CoreConfig(), PLAN), ours, options or DaemonOptions(),
                   clock=clock, log_dir=tmp_path, log=lambda line: None)
    task = asyncio.create_task(first.run())
    await asyncio.sleep(0)
    vehicle = ScriptedVehicle(theirs)
    await asyncio.wait_for(theirs.recv(), 5.0)
    vehicle.plant.schedule_fault(3.0, 6, "off")
    await vehicle.fly(fly_first)
    assert first.journal.writer.flush()
    first.journal.writer.close()
    task.cancel()  # no clean shutdown: nothing more is written
    await asyncio.gather(task, return_exceptions=True)
    await clock.advance(journal_age_s)
    if before_second is not None:
        before_second()
    ours, theirs = memory_pair()
    second = Daemon(FlightCore(AIRFRAME, TABLE, CoreConfig(), PLAN), ours, options or DaemonOptions(),
                    clock=clock, log_dir=tmp_path, log=lambda line: None)
    task = asyncio.create_task(second.run())
    await asyncio.sleep(0)
    vehicle.link = theirs
    await asyncio.wait_for(theirs.recv(), 5.0)
    await vehicle.fly(300)
    second.request_stop("test")
    await asyncio.wait_for(task, 5)
    return second, vehicle


def test_a_restart_in_flight_resumes_the_failed_set_and_the_phase(tmp_path):
    second, vehicle = asyncio.run(restart(tmp_path, 900))  # 4.5 s: hover, motor 6 failed at 3 s
    events = read_events(tmp_path / "events.jsonl")
    (resumed,) = [e for e in events if e["kind"] == "resumed"]
    assert resumed["failed"] == [6] and resumed["phase"] == "hover"
    assert second.core.failed == (6,) and second.core.controller.phase == "hover"
    after = [e for e in events if e["t_s"] > resumed["t_s"]]
    assert not [e for e in after if e["kind"] in ("fault_detected", "fault_isolated", "mode_changed")]
    s = vehicle.plant.sense()
    assert abs(-s.pos_ned_m[2] - PLAN.altitude_m) < 0.1 and not vehicle.plant.crashed  # no second climb
    assert [e["reason"] for e in events if e["kind"] == "fresh_start"] == ["no journal"]  # the first daemon's


@pytest.mark.parametrize("fly_first, age_s, reason", [
    (900, 6.0, "journal too old"),
    (60, 0.0, "journal phase ground"),
])
def test_a_restart_that_cannot_resume_starts_fresh_and_says_why(tmp_path, fly_first, age_s, reason):
    second, _ = asyncio.run(restart(tmp_path, fly_first, age_s))
    events = read_events(tmp_path / "events.jsonl")
    starts = [e for e in events if e["kind"] in ("resumed", "fresh_start")]
    assert [e["kind"] for e in starts] == ["fresh_start", "fresh_start"]  # the first daemon's: no journal
    assert starts[0]["reason"] == "no journal" and starts[1]["reason"].startswith(reason)


def test_a_journal_that_cannot_be_flown_is_a_fresh_start_not_a_crash(tmp_path, monkeypatch):
    calls = []
    original = FlightCore._reconfigure

    def broken(self, *args):  # the restore's mixer switch fails; later ones work
        calls.append(args)
        if len(calls) == 1:
            raise RuntimeError("no law")
        return original(self, *args)

    async def main():
        # the first daemon isolates motor 6 normally; the second cannot build its mixer
        return await restart(tmp_path, 900, options=None, before_second=lambda: monkeypatch.setattr(
            FlightCore, "_reconfigure", broken))

    second, vehicle = asyncio.run(main())
    events = read_events(tmp_path / "events.jsonl")
    starts = [e for e in events if e["kind"] in ("resumed", "fresh_start")]
    assert [e["kind"] for e in starts] == ["fresh_start", "fresh_start"]
    assert starts[1]["reason"] == "journal could not be applied (RuntimeError('no law'))"
    assert calls and second.exit_code == 0
    assert second.core.failed == (6,) and second.core.supervisor.healthy[5] is False  # found again, by rpm
