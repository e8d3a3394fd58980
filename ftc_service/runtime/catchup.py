"""Holding the vehicle's telemetry back after a stall of the daemon's own loop.

The kernel's receive stamp (``msg._ftc_rx_ns``) tells how long a message waited; longer
than the stall threshold (max(``STALL_MIN_S``, 4 control periods)) means the loop did
not run. Telemetry is then held in a :class:`ftc_service.runtime.backlog.Backlog` (the
newest of each kind) until an ATTITUDE at most one period old arrives or nothing more
comes for ``CATCHUP_QUIET_S``; then the stall is handed to the control loop (it reports
``loop_overrun`` and re-baselines) and the newest held samples are dispatched.
"""

from __future__ import annotations

__all__ = ["CATCHUP_QUIET_S", "CatchUp", "STALL_MIN_S", "Stall"]

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ftc_service.runtime.backlog import Backlog

# a telemetry message that waited longer than max(this, 4 control periods) to be read
# means the loop stalled (the kernel's receive stamp tells how long it waited)
STALL_MIN_S = 0.02
# a catch-up ends at an ATTITUDE at most one period old, or this long after the last
# held message (nothing more queued: in lockstep the vehicle waits for the command)
CATCHUP_QUIET_S = 0.002


@dataclass(frozen=True)
class Stall:
    """One catch-up ended: the held (kind, message) pairs, the vehicle periods queued,
    the samples dropped, and the wall-clock stall (s) if it is to be reported."""

    held: list[tuple[str, Any]]
    periods: int
    dropped: int
    stall_s: float | None


class CatchUp:
    """The stall detector and the backlog of one vehicle link.

    Parameters
    ----------
    period_s:
        The control period.
    on_stall:
        Called when a catch-up ends, before the held samples are dispatched.
    dispatch:
        Hands one held (kind, message) on to its stream's handler.
    stopped:
        True once the run is ending (a late quiet timer then does nothing).
    on_error:
        An exception of a catch-up ended by its quiet timer (nothing received may end the loop).
    """

    def __init__(self, period_s: float, on_stall: Callable[[Stall], None],
                 dispatch: Callable[[str, Any], None], stopped: Callable[[], bool],
                 on_error: Callable[[Exception], None]) -> None:
        self.period_ns = round(period_s * 1e9)
        self.stall_ns = max(round(STALL_MIN_S * 1e9), 4 * self.period_ns)
        self.backlog = Backlog()
        self.last_active_ns = 0
        self._on_stall = on_stall
        self._dispatch = dispatch
        self._stopped = stopped
        self._on_error = on_error

    def holds(self, kind: str, msg: Any, now_ns: int) -> bool:
        """True if ``msg`` is held back: the loop stalled and is reading what queued meanwhile."""
        rx_ns = getattr(msg, "_ftc_rx_ns", 0) or now_ns
        age_ns = now_ns - rx_ns
        backlog = self.backlog
        if not backlog.active:
            if age_ns <= self.stall_ns:
                return False
            if rx_ns < backlog.released_ns:  # still old, left over from the stall just handled
                backlog.start(now_ns, 0.0, report=False)
            else:
                since_ns = now_ns - self.last_active_ns if self.last_active_ns else age_ns
                backlog.start(now_ns, min(since_ns, age_ns + self.period_ns) / 1e9)
            asyncio.get_running_loop().call_later(CATCHUP_QUIET_S, self._quiet)
        if kind == "ATTITUDE" and age_ns <= self.period_ns:
            self.end(now_ns, fresh=True)
            return False
        backlog.hold(kind, msg, now_ns)
        return True

    def _quiet(self) -> None:
        backlog = self.backlog
        if not backlog.active or self._stopped():
            return
        now_ns = time.perf_counter_ns()
        wait_ns = backlog.last_hold_ns + round(CATCHUP_QUIET_S * 1e9) - now_ns
        if wait_ns > 0:
            asyncio.get_running_loop().call_later(wait_ns / 1e9, self._quiet)
            return
        try:
            self.end(now_ns, fresh=False)
        except Exception as err:  # nothing received may end the loop (as in on_vehicle_message)
            self._on_error(err)

    def end(self, now_ns: int, fresh: bool) -> None:
        """Hand the stall to the loop, then the newest held samples to their streams
        (``fresh``: an ATTITUDE just arrived in time and ends it; it is newer than the held one)."""
        backlog = self.backlog
        report = backlog.report
        stall_s = backlog.stall_s
        held = backlog.take(now_ns)
        periods = backlog.attitudes + (1 if fresh else 0)
        dropped = backlog.dropped + (1 if fresh and backlog.attitudes else 0)
        self._on_stall(Stall(held, periods, dropped, stall_s if report else None))
        for kind, m in held:
            if kind == "ATTITUDE" and fresh:
                continue  # the fresh one that ended the catch-up is newer
            self._dispatch(kind, m)
