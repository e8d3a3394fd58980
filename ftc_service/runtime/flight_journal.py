"""The daemon's side of the journal: the start-up decision and the snapshots.

A restarted daemon reads the ``state.json`` a killed one left
(:mod:`ftc_service.runtime.journal`); at the first ATTITUDE it resumes from it if it is
recent and the vehicle flies (``resumed``), else starts fresh and says why
(``fresh_start``). No command leaves before that decision (it waits up to
``RESUME_POSITION_WAIT_S`` of vehicle time for a position). Afterwards the flight state
is offered to the writer thread on each change and at 1 Hz.

A fresh start still keeps the journal's failed set (and stuck rotors, mixer, control
mode) when the journal is well formed, of this airframe and of the same vehicle boot
(the vehicle time has not gone back: no power cycle, so no repair), whatever its age:
a motor that died before a touchdown is still dead at the next take-off. When the kept
set is not one the table calls ``controllable``, no take-off starts (scripted or
commanded: the controller's ``takeoff_hold``) unless ``allow_degraded_takeoff`` is set
(``ftc run --allow-degraded-takeoff``).
"""

from __future__ import annotations

__all__ = ["FlightJournal", "RESUME_POSITION_WAIT_S"]

from collections.abc import Callable
from pathlib import Path
from typing import Any

from ftc_service.control.events import Event
from ftc_service.runtime.clock import WallClock
from ftc_service.runtime.journal import JournalRead, JournalWriter, read_journal
from ftc_service.runtime.options import Core
from ftc_service.runtime.reporting import FlightStatus, Reporter

# a restart waits at most this long (vehicle s) for a position to tell whether it flies
RESUME_POSITION_WAIT_S = 0.25


class FlightJournal:
    """The start-up decision still to take (``pending``) and the journal writer.

    Parameters
    ----------
    core:
        The control core (its flight state is what is journalled).
    path:
        The journal file; None writes none (and nothing is resumed).
    window_s:
        How old a journal may be to be resumed (0: never resume).
    clock:
        The wall clock (the journal's age).
    reporter, status:
        The reports (``resumed``, ``fresh_start``) and the loop's state (the mode resumed).
    log:
        Where progress lines go.
    allow_degraded_takeoff:
        Let a kept failed set that is not ``controllable`` take off again.
    """

    def __init__(self, core: Core, path: Path | None, window_s: float, clock: WallClock, reporter: Reporter,
                 status: FlightStatus, log: Callable[[str], None], *, allow_degraded_takeoff: bool = False) -> None:
        self.core = core
        self.allow_degraded_takeoff = allow_degraded_takeoff
        self.clock = clock
        self.reporter = reporter
        self.status = status
        self.log = log
        self.writer: JournalWriter | None = None
        self._start: JournalRead | None = None   # the start-up decision still to take
        self._start_t: float | None = None
        self._key: tuple[Any, ...] | None = None
        self._next = 0.0
        self._path = path
        self._window_s = window_s
        if path is not None:
            self._open(path, window_s)

    def _open(self, path: Path, window_s: float) -> None:
        """Read the journal a killed daemon left (the start-up decision waits for telemetry)
        and start the writer thread; nothing is written before that decision."""
        af = getattr(self.core, "airframe", None)
        airframe = getattr(af, "name", None)
        if af is None or airframe is None:
            return  # a core without flight state (tests): no journal
        read = read_journal(path, airframe, window_s, self.clock.time_usec() / 1e6, n_motors=af.n_motors)
        self._start = read if window_s > 0 else JournalRead(None, "resume_window_s is 0", read.age_s, read.checked)
        self.writer = JournalWriter(path)

    def reopen(self) -> None:
        """Read the journal again and take the start-up decision anew (a standby taking
        over: the journal is the active's, written at most 1 s ago)."""
        af = getattr(self.core, "airframe", None)
        airframe = getattr(af, "name", None)
        if self._path is None or af is None or airframe is None:
            return
        read = read_journal(self._path, airframe, self._window_s, self.clock.time_usec() / 1e6, n_motors=af.n_motors)
        self._start = read if self._window_s > 0 else JournalRead(None, "resume_window_s is 0", read.age_s,
                                                                   read.checked)
        self._start_t = None
        self._key = None

    @property
    def pending(self) -> bool:
        """The start-up decision is still to take."""
        return self._start is not None

    def decide(self, t_s: float) -> bool:
        """Resume from the journal or start fresh; False while waiting for a position."""
        read = self._start
        assert read is not None
        core = self.core
        state = read.state
        reason = read.reason
        if state is not None:
            pos = core.position
            if pos is None:
                if self._start_t is None:
                    self._start_t = t_s
                if t_s - self._start_t < RESUME_POSITION_WAIT_S:
                    return False
                reason = "no position telemetry to tell whether the vehicle flies"
            else:
                reason = self._refusal(state, t_s, pos.pos_ned_m)
        self._start = None
        if reason is None and state is not None:  # a usable journal (JournalRead.reason None)
            try:
                core.restore_flight(state, t_s)
            except Exception as err:  # a journal that passed the checks but cannot be flown
                reason = f"journal could not be applied ({err!r})"
        detector = getattr(getattr(core, "detector", None), "name", None)
        if reason is None and state is not None:
            self.reporter.announced_failed = tuple(core.failed)
            self.status.mode = state["mode"]
            self.log(f"resumed from the journal ({read.age_s:.2f} s old): failed {list(core.failed)}, "
                     f"phase {state['phase']}")
            self.reporter.report(Event(t_s, "resumed", failed=tuple(core.failed),
                                       extra={"phase": state["phase"], "mode": state["mode"],
                                              "control_mode": state["control_mode"], "detector": detector,
                                              "journal_age_s": round(read.age_s or 0.0, 3),
                                              "journal_vehicle_time_s": state["vehicle_time_s"]}))
        else:
            extra = {"reason": reason, "detector": detector, **self._keep_failed(read.checked, t_s)}
            self.log(f"fresh start: {reason}" + (f"; failed {list(core.failed)} kept" if core.failed else ""))
            self.reporter.announced_failed = tuple(core.failed)
            self.reporter.report(Event(t_s, "fresh_start", failed=tuple(core.failed), extra=extra))
        return True

    def _keep_failed(self, doc: dict[str, Any] | None, t_s: float) -> dict[str, Any]:
        """Know the failed set of a journal that is not resumed, if it is of this vehicle
        boot; hold take-off on a set that is not ``controllable``. What the
        ``fresh_start`` event says of it."""
        if doc is None or not doc["failed"]:
            return {}
        if t_s + 1.0 < doc["vehicle_time_s"]:
            return {"failed_forgotten": list(doc["failed"]), "why": "the vehicle restarted"}
        core = self.core
        try:
            core.restore_failed(doc, t_s)
        except Exception as err:  # no mixer for it: found again by the detector, as before
            return {"failed_forgotten": list(doc["failed"]), "why": f"could not be applied ({err!r})"}
        status = str(core.supervisor.status_of(core.failed).value)
        out: dict[str, Any] = {"failed_kept": list(core.failed), "table_status": status}
        if status != "controllable" and not self.allow_degraded_takeoff:
            hold = (f"motors {list(core.failed)} failed ({status}); restart with "
                    "--allow-degraded-takeoff to fly on them")
            core.controller.takeoff_hold = hold
            out["takeoff_hold"] = hold
            self.reporter.text(f"FTC: take-off held: {hold}", "critical")
        return out

    def _refusal(self, state: dict[str, Any], t_s: float, pos_ned_m: Any) -> str | None:
        """Why the journal cannot be resumed with the vehicle at ``pos_ned_m``, or None."""
        core = self.core
        if t_s + 1.0 < state["vehicle_time_s"]:
            return f"vehicle time {t_s:.2f} s is before the journal's {state['vehicle_time_s']:.2f} s (vehicle restarted)"
        if state["phase"] not in ("takeoff", "hover", "landing") or state["origin_ned_m"] is None:
            return f"journal phase {state['phase']}: the vehicle was not flying"
        if state["plan"] != (core.plan.model_dump(mode="json") if core.plan is not None else None):
            return "the flight plan differs from the journal's"
        height = state["origin_ned_m"][2] - float(pos_ned_m[2])
        if height < core.controller.config.touchdown_altitude_m:
            return f"telemetry shows the vehicle on the ground ({height:.2f} m above the take-off point)"
        return None

    def offer(self, t_s: float, now_wall: float) -> None:
        """Hand the writer thread a snapshot on a change of flight state, and at 1 Hz."""
        writer = self.writer
        if writer is None:
            return
        key = self.core.flight_key()
        if key != self._key or now_wall >= self._next:
            self._key = key
            self._next = now_wall + 1.0
            writer.offer({**self.core.flight_state(), "vehicle_time_s": t_s,
                          "wall_time_s": self.clock.time_usec() / 1e6})
