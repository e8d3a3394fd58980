"""Telemetry loss in wall time: the daemon stops commanding when ATTITUDE stays away.

ATTITUDE silent for ``telemetry_timeout_s`` of wall time (the vehicle's silence,
``vehicle_silent``, or the daemon's own pause, ``daemon_paused``): ``telemetry_lost`` is
reported and no commands are sent (flying blind is worse than the vehicle's own
failsafe); the first ATTITUDE after it is ``telemetry_restored``.
"""

from __future__ import annotations

__all__ = ["TelemetryWatch"]

from collections.abc import Callable

from ftc_service.control.events import Event
from ftc_service.runtime.clock import WallClock
from ftc_service.runtime.options import Tuning
from ftc_service.runtime.reporting import DaemonStats, FlightStatus, Reporter


class TelemetryWatch:
    """Judges the vehicle's silence and reports loss and return.

    Parameters
    ----------
    tuning:
        The core and the live options (``telemetry_timeout_s`` may change in flight).
    status, stats, reporter:
        The loop's state, the counters, the reports.
    clock:
        The wall clock.
    stall_ns:
        The stall threshold of the vehicle link (a daemon late by more did not run).
    vehicle_time:
        The vehicle clock's time now (s).
    log:
        Where progress lines go.
    """

    def __init__(self, tuning: Tuning, status: FlightStatus, stats: DaemonStats, reporter: Reporter,
                 clock: WallClock, stall_ns: Callable[[], int], vehicle_time: Callable[[], float],
                 log: Callable[[str], None]) -> None:
        self.tuning = tuning
        self.status = status
        self.stats = stats
        self.reporter = reporter
        self.clock = clock
        self.stall_ns = stall_ns
        self.vehicle_time = vehicle_time
        self.log = log
        self._cause = "vehicle_silent"
        self._gap_s = 0.0

    async def run(self) -> None:
        """Telemetry loss in wall time. A tick that comes late by more than a tick means
        the daemon itself did not run: the vehicle loop first reads what queued meanwhile
        (its stall is a ``loop_overrun``), and the next tick judges the vehicle."""
        timeout = self.tuning.options.telemetry_timeout_s
        tick = min(timeout / 5.0, 0.1)
        late_limit = max(tick, self.stall_ns() / 1e9)
        clock, status = self.clock, self.status
        due = clock.monotonic() + tick
        while True:
            await clock.sleep(max(0.0, due - clock.monotonic()))
            now = clock.monotonic()
            late = now - due
            if timeout != self.tuning.options.telemetry_timeout_s:  # set in flight (parameter FTC_TEL_TMO)
                timeout = self.tuning.options.telemetry_timeout_s
                tick = min(timeout / 5.0, 0.1)
                late_limit = max(tick, self.stall_ns() / 1e9)
            due = now + tick
            if late > late_limit:
                continue
            last = status.last_attitude_wall
            if last is not None and not status.telemetry_lost and now - last > timeout:
                self.lost("vehicle_silent", now - last)

    def lost(self, cause: str, gap_s: float, t_s: float | None = None) -> None:
        """No control for longer than ``telemetry_timeout_s`` of wall time: ``cause`` is
        ``vehicle_silent`` (no ATTITUDE came) or ``daemon_paused`` (the daemon did not run)."""
        self.status.telemetry_lost = True
        self._cause = cause
        self._gap_s = gap_s
        self.stats.telemetry_losses += 1
        t_s = self.vehicle_time() if t_s is None else t_s
        self.log(f"telemetry lost at vehicle time {t_s:.3f} s ({cause}, {gap_s:.3f} s); "
                 "waiting for it to return")
        self.reporter.report(Event(t_s, "telemetry_lost", failed=tuple(self.tuning.core.failed),
                                   extra={"timeout_s": self.tuning.options.telemetry_timeout_s, "cause": cause,
                                          "silent_s": round(gap_s, 4)}))
        self.reporter.flush_tlog()

    def restored(self, t_s: float, wall_gap_s: float | None) -> None:
        """The first ATTITUDE after a loss (vehicle time ``t_s``; ``wall_gap_s`` since the last one)."""
        status = self.status
        status.telemetry_lost = False
        gap = t_s - (status.last_attitude_t if status.last_attitude_t is not None else t_s)
        status.last_attitude_t = None  # the gap is not a run of missed periods
        self.log(f"telemetry restored at vehicle time {t_s:.3f} s")
        self.reporter.report(Event(t_s, "telemetry_restored", failed=tuple(self.tuning.core.failed),
                                   extra={"gap_s": round(max(wall_gap_s if wall_gap_s is not None else gap,
                                                             self._gap_s), 4),
                                          "vehicle_gap_s": round(gap, 6), "cause": self._cause}))
