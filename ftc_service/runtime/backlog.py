"""The telemetry that queued up while the daemon's loop stood still (a stall).

After a stall (the process was paused, descheduled, or a period ran long) the socket
holds everything the vehicle sent meanwhile. Stepping the core on each of those old
samples would pair them with commands the vehicle never applied at their times (it held
the last command through the stall), which the detectors would take for faults. The
daemon instead holds the backlog in a :class:`Backlog` (only the newest sample of each
kind is kept, the rest is counted and dropped) and acts on the newest sample once it
has caught up.
"""

from __future__ import annotations

from typing import Any

from ftc_service.runtime import codec
__all__ = ["Backlog", "TELEMETRY_KINDS"]

TELEMETRY_KINDS = frozenset({"ATTITUDE", "LOCAL_POSITION_NED", "ESC_STATUS",
                             f"UNKNOWN_{codec.MSG_ID_ESC_STATUS}"})


class Backlog:
    """Newest telemetry held during one catch-up, and what it measured.

    Attributes
    ----------
    active
        A catch-up is under way (messages are being held).
    stall_s
        Wall-clock length of the stall that started it (s).
    report
        False when the catch-up only picks up old messages left over from the stall
        already reported.
    attitudes
        ATTITUDE messages held (the vehicle's periods that went by unanswered).
    dropped
        Telemetry messages replaced by a newer one of their kind.
    """

    def __init__(self) -> None:
        self.active = False
        self.stall_s = 0.0
        self.report = True
        self.attitudes = 0
        self.dropped = 0
        self.started_ns = 0
        self.last_hold_ns = 0
        self.released_ns = 0
        self._held: dict[Any, Any] = {}

    def start(self, now_ns: int, stall_s: float, report: bool = True) -> None:
        """Begin holding (``report`` False: continue after a release, no new stall)."""
        self.active = True
        self.stall_s = stall_s
        self.report = report
        self.attitudes = 0
        self.dropped = 0
        self.started_ns = self.last_hold_ns = now_ns
        self._held = {}

    def hold(self, kind: str, msg: Any, now_ns: int) -> None:
        """Keep ``msg`` if it is the newest of its kind (ESC_STATUS: of its half)."""
        self.last_hold_ns = now_ns
        if kind == "ATTITUDE":
            self.attitudes += 1
            key: Any = kind
        elif kind == "LOCAL_POSITION_NED":
            key = kind
        else:
            status = codec.decode_esc_status(msg)
            key = ("ESC", status.index if status is not None else -1)
        if key in self._held:
            self.dropped += 1
        self._held[key] = msg

    def take(self, now_ns: int) -> list[tuple[str, Any]]:
        """End the catch-up; the held messages as (kind, msg): position, ESC halves, ATTITUDE last."""
        held, self._held = self._held, {}
        self.active = False
        self.released_ns = now_ns
        out: list[tuple[str, Any]] = []
        if "LOCAL_POSITION_NED" in held:
            out.append(("LOCAL_POSITION_NED", held["LOCAL_POSITION_NED"]))
        esc = [(k, m) for k, m in held.items() if isinstance(k, tuple)]
        esc.sort(key=lambda km: (_esc_time(km[1]), km[0][1]))
        out += [(m.get_type(), m) for _, m in esc]
        if "ATTITUDE" in held:
            out.append(("ATTITUDE", held["ATTITUDE"]))
        return out


def _esc_time(msg: Any) -> float:
    status = codec.decode_esc_status(msg)
    return status.t_s if status is not None else 0.0
