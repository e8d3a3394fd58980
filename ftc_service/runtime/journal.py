"""The daemon's flight-state journal: ``state.json`` in the log directory.

A daemon that is killed and restarted (a crash, systemd) while the vehicle flies must
not forget what it knew: which motors failed (and the mixer they need), the stuck
rotors' thrust, the control mode, the flight phase, the take-off point and references.
The journal holds that state (:meth:`ftc_service.control.core.FlightCore.flight_state`) plus
the vehicle time and the wall time of the write.

Writes happen on a thread of their own (:class:`JournalWriter`), never inside a control
period: the loop only hands over a snapshot (a dict reference). Each write is atomic:
a temporary file in the same directory, flushed and fsynced, then ``os.replace`` (and
the directory fsynced), so a reader sees the old or the new journal, never a torn one.

:func:`read_journal` checks a journal before a restart uses it: readable JSON of this
format and version, the same airframe, written recently enough (wall time). Anything
else is refused with a reason, never an exception.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["JOURNAL_FORMAT", "JOURNAL_NAME", "JOURNAL_VERSION", "JournalRead", "JournalWriter",
           "read_journal", "write_atomic"]

JOURNAL_NAME = "state.json"
JOURNAL_FORMAT = "octo-ftc-flight-state"
JOURNAL_VERSION = 1
_PHASES = ("ground", "takeoff", "hover", "landing", "landed")
_CONTROL_MODES = ("full", "yaw_sacrificed", "emergency")
_NUMBERS = ("yaw_ref_rad", "altitude_ref_m", "phase_t_s", "phase_altitude_m", "descent_rate_m_s",
            "vehicle_time_s", "wall_time_s")


def write_atomic(path: Path, text: str) -> None:
    """Replace ``path`` by ``text`` atomically: temp file, fsync, ``os.replace``, fsync the directory."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:  # a platform that cannot open directories: the replace is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@dataclass(frozen=True, slots=True)
class JournalRead:
    """What :func:`read_journal` found: the state to resume from, or why not."""

    state: dict[str, Any] | None
    reason: str | None          # None when ``state`` is usable
    age_s: float | None = None  # wall time since the last write
    # the journal when it is well formed and of this airframe, whatever its age: what a
    # fresh start keeps of it (the failed set, docs/daemon.md "The flight-state journal")
    checked: dict[str, Any] | None = None


def _check(doc: Any, airframe: str, n_motors: int) -> str | None:
    """Why ``doc`` is not a usable journal for ``airframe`` (of ``n_motors`` motors), or None."""
    if not isinstance(doc, dict) or doc.get("format") != JOURNAL_FORMAT:
        return "not an octo-ftc flight-state journal"
    if doc.get("version") != JOURNAL_VERSION:
        return f"journal version {doc.get('version')!r}, expected {JOURNAL_VERSION}"
    if doc.get("airframe") != airframe:
        return f"journal of airframe {doc.get('airframe')!r}, this daemon flies {airframe!r}"
    for key in _NUMBERS:
        v = doc.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return f"journal field {key} is not a finite number"
    failed = doc.get("failed")
    if (not isinstance(failed, list) or not all(isinstance(m, int) and not isinstance(m, bool)
                                                and 1 <= m <= n_motors for m in failed)
            or len(set(failed)) != len(failed)):
        return f"journal field failed is not a list of distinct motors 1..{n_motors} of {airframe}"
    stuck = doc.get("stuck_rad_s")
    if not isinstance(stuck, dict) or not all(
            k.isascii() and k.isdigit() and int(k) in failed and isinstance(v, (int, float))
            and not isinstance(v, bool) and math.isfinite(v) and v >= 0 for k, v in stuck.items()):
        return "journal field stuck_rad_s is not a map of failed motors to speeds"
    if doc.get("phase") not in _PHASES or doc.get("control_mode") not in _CONTROL_MODES:
        return "journal phase or control_mode unknown"
    if not isinstance(doc.get("mode"), str):
        return "journal field mode is not a string"
    origin = doc.get("origin_ned_m")
    if origin is not None and not (isinstance(origin, list) and len(origin) == 3 and all(
            isinstance(x, (int, float)) and math.isfinite(x) for x in origin)):
        return "journal field origin_ned_m is not a NED point"
    integral = doc.get("integral")
    if not (isinstance(integral, list) and len(integral) == 3 and all(
            isinstance(x, (int, float)) and math.isfinite(x) for x in integral)):
        return "journal field integral is not three numbers"
    if not isinstance(doc.get("plan"), dict):
        return "journal field plan is missing"
    return None


def read_journal(path: Path, airframe: str, window_s: float, now_wall_s: float | None = None, *,
                 n_motors: int) -> JournalRead:
    """Read and check the journal at ``path`` for a restart of a daemon flying ``airframe``
    (its name; ``n_motors`` its motor count, the range of the failed motors).

    Refused (``state`` None, ``reason`` says why): no file, unreadable, not JSON, another
    format or version, another airframe, a field out of range, or last written more
    than ``window_s`` of wall time ago (or in the future: the clock moved).
    """
    now = time.time() if now_wall_s is None else now_wall_s
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return JournalRead(None, "no journal")
    except (OSError, UnicodeDecodeError) as err:
        return JournalRead(None, f"journal unreadable ({getattr(err, 'strerror', None) or err})")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        return JournalRead(None, f"journal corrupt ({err.msg} at line {err.lineno})")
    reason = _check(doc, airframe, n_motors)
    if reason is not None:
        return JournalRead(None, reason)
    age = now - float(doc["wall_time_s"])
    if age > window_s:
        return JournalRead(None, f"journal too old ({age:.1f} s > resume_window_s {window_s:g} s)", age, doc)
    if age < -1.0:
        return JournalRead(None, f"journal written {-age:.1f} s in the future (wall clock moved)", age, doc)
    return JournalRead(doc, None, age, doc)


class JournalWriter:
    """Writes the newest offered flight state to ``state.json`` on its own thread.

    :meth:`offer` is what the control loop calls: it stores a reference and wakes the
    thread (no I/O, no encoding). Snapshots offered faster than the disk takes them are
    coalesced: only the newest is written. Write errors are counted (``errors``) and the
    next snapshot is tried again; they never reach the loop.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.writes = 0
        self.errors = 0
        self.last_error: str | None = None
        self._pending: dict[str, Any] | None = None
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="ftc-journal", daemon=True)
        self._thread.start()

    def offer(self, snapshot: dict[str, Any]) -> None:
        """Queue ``snapshot`` (it must not be changed afterwards) for writing."""
        with self._cond:
            self._pending = snapshot
            self._cond.notify()

    def close(self, timeout_s: float = 2.0) -> None:
        """Write what is pending, then stop the thread."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout_s)

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Wait until nothing is pending (tests); True if done within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._cond:
                if self._pending is None and not self._busy:
                    return True
            time.sleep(0.001)
        return False

    _busy = False

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                snapshot, self._pending = self._pending, None
                self._busy = snapshot is not None
                closed = self._closed
            if snapshot is not None:
                try:
                    write_atomic(self.path, json.dumps(
                        {"format": JOURNAL_FORMAT, "version": JOURNAL_VERSION, **snapshot}, indent=1))
                    self.writes += 1
                except (OSError, TypeError, ValueError) as err:
                    self.errors += 1
                    self.last_error = str(err)
                finally:
                    self._busy = False
            if closed and self._pending is None:
                return
