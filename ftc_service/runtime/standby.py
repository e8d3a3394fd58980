"""Hot standby and fencing: which of two daemons on one vehicle commands it.

Two ``ftc run`` on the companion computer share a state directory (``state_dir``: the
journal ``state.json`` and the seat file ``seat``) and listen to the same telemetry (each
is a peer of the vehicle's ``udpin`` port; the vehicle streams to every peer it hears).
One commands; the other (``--standby``) runs the same loop without commanding: telemetry
in, the input gate and the vehicle clock, samples into its core, which is built and warm.

**The seat file** (:class:`SeatFile`, 24 bytes, memory-mapped): the term of the daemon
that commands, its pid, and the CLOCK_MONOTONIC time (ns) of its last motor command,
written by it on every command (an 8-byte store to a shared page: no system call, no
disk). A term only grows: a takeover takes the next one, under ``flock``, so no two
daemons hold the same term.

**Takeover.** A daemon that does not command takes the seat once the holder's last
command is older than ``takeover_s`` (default :data:`TAKEOVER_S` = 0.2 s) and it has
itself handled more than :data:`MIN_MISSED` ATTITUDEs since that command (the telemetry
flowed and the holder did not answer it: a gap of the telemetry silences both), checked
on every ATTITUDE it receives. Why 0.2 s: the active must survive its own stalls without
being replaced (65-140 ms were measured under a ground-station flood, issue 21), and the
standby must command well inside the vehicle's 0.5 s ESC failsafe: 0.2 s + one telemetry
period + the resume (about 1 ms: the journal read and the core restore) leaves about
0.29 s. At term 0 (no daemon has commanded yet) a daemon started without ``--standby``
takes the seat at its first ATTITUDE, a standby ``takeover_s`` after its own first.

On takeover the daemon (1) claims the term in the seat file, (2) sends the vehicle a
seat claim (COMMAND_LONG ``MAV_CMD_FTC_TAKE_SEAT`` = 31010, param1 = term; repeated with
each HEARTBEAT), (3) re-reads the journal and takes the restart decision (``resumed``
with the failed set, the phase and the references the active left, at most 1 s old), then
commands. Event ``took_over`` (``term``, ``silent_s``).

**Fencing.** The vehicle (the SITL's :mod:`sitl.seat`) refuses a claim whose term is not
higher than its seat's and, while a term holds the seat, every motor command from
another address, and tells that address so (STATUSTEXT ``FTC seat: refused ...``). The
daemon itself checks the seat file before each command: a daemon that finds a higher
term there (it was paused, the standby took over) sends nothing more, reports
``fenced`` (event and STATUSTEXT) and becomes the standby; so does one whose seat claim
the vehicle answers with COMMAND_ACK denied (two daemons without a shared seat file). A split brain (both alive,
e.g. after a pause, or a seat file that is not shared) therefore resolves to the higher
term: the lower is refused by the vehicle and, on one host, stops by itself.
"""

from __future__ import annotations

__all__ = ["MAV_CMD_FTC_TAKE_SEAT", "MIN_MISSED", "SEAT_NAME", "Seat", "SeatFile", "SeatGate", "TAKEOVER_S"]

import fcntl
import mmap
import os
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ftc_service.control.events import Event

#: The seat file's name in the state directory.
SEAT_NAME = "seat"
#: Default takeover timeout (s of the holder's silence); see the module docstring.
TAKEOVER_S = 0.2
#: ATTITUDEs a standby must have handled since the holder's last command before it takes
#: over: telemetry flowed while the holder was silent (after a gap in the telemetry
#: itself, which silences the holder too, the standby does not take over at once)
MIN_MISSED = 10
#: COMMAND_LONG command id of a seat claim (MAV_CMD_USER_1; param1 = the term).
MAV_CMD_FTC_TAKE_SEAT = 31010
_RECORD = struct.Struct("<QQQ")  # term, pid, last command (CLOCK_MONOTONIC ns)
_LAST_AT = 16


class SeatFile:
    """The shared seat record (module docstring), mapped from ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            if os.fstat(fd).st_size < mmap.PAGESIZE:
                os.ftruncate(fd, mmap.PAGESIZE)
            self._map = mmap.mmap(fd, mmap.PAGESIZE)
        except OSError:
            os.close(fd)
            raise
        self._fd = fd

    def read(self) -> tuple[int, int, int]:
        """(term, pid, last command ns) as last written."""
        term, pid, last_ns = _RECORD.unpack_from(self._map, 0)
        return int(term), int(pid), int(last_ns)

    def claim(self, now_ns: int) -> int:
        """Take the next term for this process; the term."""
        fcntl.flock(self._fd, fcntl.LOCK_EX)
        try:
            term = self.read()[0] + 1
            _RECORD.pack_into(self._map, 0, term, os.getpid(), now_ns)
            return term
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)

    def beat(self, term: int, now_ns: int) -> bool:
        """Record a command of ``term`` at ``now_ns``; False if a higher term holds the seat."""
        if _RECORD.unpack_from(self._map, 0)[0] != term:
            return False
        struct.pack_into("<Q", self._map, _LAST_AT, now_ns)
        return True

    def close(self) -> None:
        self._map.close()
        os.close(self._fd)


class Seat:
    """Whether this daemon commands now, and its transitions (``took_over``, ``fenced``).

    Parameters
    ----------
    file:
        The shared seat file.
    standby:
        Started as the standby (``--standby``): at term 0 wait ``takeover_s`` too.
    takeover_s:
        The holder's silence (s) after which this daemon takes the seat.
    """

    def __init__(self, file: SeatFile, standby: bool, takeover_s: float) -> None:
        self.file = file
        self.standby = standby
        self.takeover_ns = int(takeover_s * 1e9)
        self.term = 0            # the term this daemon holds (0: none)
        self.commanding = False
        self._since_ns: int | None = None  # first poll (its first ATTITUDE), or when fenced
        self._beat_seen = -1  # the holder's last command as last read, and the ATTITUDEs
        self._missed = 0      # this daemon handled since (the holder missed them)

    def silence_s(self, now_ns: int) -> float:
        """How long the seat has had no command (s): the holder's silence, or at term 0
        the time since this daemon started waiting."""
        term, _, last_ns = self.file.read()
        if self._since_ns is None:
            self._since_ns = now_ns
        return (now_ns - (last_ns if term else self._since_ns)) / 1e9

    def poll(self, now_ns: int) -> str | None:
        """Check the seat before a period's command: ``"took_over"``, ``"fenced"`` or None."""
        if self.commanding:
            if self.file.beat(self.term, now_ns):
                return None
            self.commanding = False
            self._since_ns = now_ns
            return "fenced"
        term = self.file.read()[0]
        if term == 0 and not self.standby:
            return self._take(now_ns)
        last_ns = self.file.read()[2]
        if last_ns != self._beat_seen:
            self._beat_seen, self._missed = last_ns, 0
        self._missed += 1
        if self.silence_s(now_ns) * 1e9 > self.takeover_ns and (self._missed > MIN_MISSED or term == 0):
            return self._take(now_ns)
        return None

    def resign(self, now_ns: int) -> bool:
        """The vehicle refused this daemon's claim: stop commanding (True if it was)."""
        was, self.commanding = self.commanding, False
        if was:
            self._since_ns = now_ns
        return was

    def _take(self, now_ns: int) -> str:
        self.term = self.file.claim(now_ns)
        self.commanding = True
        return "took_over"


class SeatGate:
    """The control loop's check before each period (:class:`Seat` wired to the parts):
    True to command; False to shadow (the sample goes into the core, nothing is sent).

    Parameters
    ----------
    seat:
        The seat.
    core, journal, reporter, notifier:
        The daemon's parts: the samples, the restart decision at a takeover, the events,
        the watchdog pings of a standby.
    send:
        Sends one packet to the vehicle (logged).
    encoder_mav:
        The daemon's MAVLink encoder (``Encoder.mav``) for the seat claim.
    target:
        The vehicle's (system, component).
    vehicle_time:
        The control clock's time now (s), for the events outside a period.
    """

    def __init__(self, seat: Seat, core: Any, journal: Any, reporter: Any, notifier: Any,
                 send: Callable[[bytes], None], encoder_mav: Any, target: tuple[int, int],
                 vehicle_time: Callable[[], float] = lambda: 0.0) -> None:
        self.vehicle_time = vehicle_time
        self.seat = seat
        self.core = core
        self.journal = journal
        self.reporter = reporter
        self.notifier = notifier
        self._send = send
        self._mav = encoder_mav
        self._target = target

    def claim_packet(self) -> bytes:
        """COMMAND_LONG MAV_CMD_FTC_TAKE_SEAT with this daemon's term."""
        from ftc_link.framing import pack_next

        msg = self._mav.command_long_encode(self._target[0], self._target[1], MAV_CMD_FTC_TAKE_SEAT, 0,
                                            float(self.seat.term), 0, 0, 0, 0, 0, 0)
        return pack_next(self._mav, msg)

    def heartbeat(self) -> None:
        """With each HEARTBEAT: the claim again while commanding (a lost claim is repaired)."""
        if self.seat.commanding:
            self._send(self.claim_packet())

    def on_ack(self, msg: Any) -> None:
        """COMMAND_ACK from the vehicle: a refused seat claim fences this daemon (another,
        with a higher term, holds the seat: a split brain without a shared seat file)."""
        if getattr(msg, "command", None) != MAV_CMD_FTC_TAKE_SEAT or msg.result == 0:  # 0: MAV_RESULT_ACCEPTED
            return
        seat = self.seat
        if seat.resign(time.monotonic_ns()):
            self.reporter.report(Event(self.vehicle_time(), "fenced", failed=tuple(self.core.failed),
                                       extra={"term": seat.term, "seat_term": seat.file.read()[0], "by": "vehicle",
                                              "result": int(msg.result)}))
            self.reporter.text(f"FTC: fenced, the vehicle refused term {seat.term}; standing by", "critical")

    def __call__(self, t_s: float, sample: Any, now_wall: float) -> bool:
        seat = self.seat
        now_ns = time.monotonic_ns()
        silent_s = None if seat.commanding else seat.silence_s(now_ns)
        verdict = seat.poll(now_ns)
        failed = tuple(self.core.failed)
        if verdict == "took_over":
            self.journal.reopen()
            self._send(self.claim_packet())
            self.reporter.report(Event(t_s, "took_over", failed=failed, extra={
                "term": seat.term, "silent_s": round(silent_s or 0.0, 4), "standby": seat.standby}))
            self.reporter.text(f"FTC: commanding, term {seat.term}", "warning")
        elif verdict == "fenced":
            holder = seat.file.read()[0]
            self.reporter.report(Event(t_s, "fenced", failed=failed, extra={"term": seat.term, "seat_term": holder,
                                                                        "by": "seat file"}))
            self.reporter.text(f"FTC: fenced, term {holder} holds the seat; standing by", "critical")
        if seat.commanding:
            return True
        self.core.on_attitude(sample)
        self.notifier.watchdog(now_wall)
        return False
