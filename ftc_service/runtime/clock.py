"""The clock seam: vehicle time from message stamps, wall time only where needed.

The control loop runs on vehicle time (:class:`VehicleClock`, fed from ATTITUDE's
``time_boot_ms`` and the like), so a lockstep run is deterministic whatever the host's
speed. Wall time (:class:`SystemClock`) serves only what the vehicle cannot time:
the heartbeat period, the telemetry-loss timeout and the flight log's timestamps.
Tests replace it by :class:`ManualClock`, whose time moves only when told to.
"""

from __future__ import annotations

import asyncio
import enum
import heapq
import itertools
import time
from typing import Protocol

__all__ = ["BOOT_MS_WRAP_S", "ClockVerdict", "ManualClock", "SystemClock", "VehicleClock", "WallClock"]


class WallClock(Protocol):
    """Wall time as the daemon uses it."""

    def monotonic(self) -> float:
        """Seconds on a monotonic clock (timeouts, periods)."""

    def time_usec(self) -> int:
        """Microseconds since the Unix epoch (flight log stamps)."""

    async def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` of this clock's time."""


class SystemClock:
    """The host's clocks (``time.monotonic``, ``time.time``) and ``asyncio.sleep``."""

    def monotonic(self) -> float:
        return time.monotonic()

    def time_usec(self) -> int:
        return time.time_ns() // 1000

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)


class ManualClock:
    """A wall clock for tests: time advances only by :meth:`advance`.

    Coroutines sleeping on it wake when the advanced time passes their deadline, in
    deadline order.
    """

    def __init__(self, start_s: float = 0.0, epoch_usec: int = 1_700_000_000_000_000) -> None:
        self._now_s = start_s
        self._epoch_usec = epoch_usec
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._counter = itertools.count()

    def monotonic(self) -> float:
        return self._now_s

    def time_usec(self) -> int:
        return self._epoch_usec + int(round(self._now_s * 1e6))

    async def sleep(self, seconds: float) -> None:
        future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (self._now_s + max(seconds, 0.0), next(self._counter), future))
        await future

    async def advance(self, seconds: float) -> None:
        """Move time forward by ``seconds``, waking each sleeper whose deadline passed and
        letting it run before the next one (so periodic tasks tick as often as due)."""
        target = self._now_s + seconds
        while self._sleepers and self._sleepers[0][0] <= target:
            deadline, _, future = heapq.heappop(self._sleepers)
            self._now_s = max(self._now_s, deadline)
            if not future.done():
                future.set_result(None)
            for _ in range(5):  # let the woken task run up to its next await
                await asyncio.sleep(0)
        self._now_s = target
        await asyncio.sleep(0)


class ClockVerdict(enum.Enum):
    """What :meth:`VehicleClock.offer` made of one ATTITUDE stamp."""

    ACCEPTED = "accepted"          # on the current time base, newer than the last one
    STALE = "stale"                # at or before the last accepted stamp (a repeat, a replay)
    QUARANTINED = "quarantined"    # too far ahead of the prediction: held, not flown
    REBOOT = "reboot"              # a new time base, adopted after enough agreeing samples


#: ``time_boot_ms`` is a uint32: it wraps after 2^32 ms (about 49.7 days).
BOOT_MS_WRAP_S = 2**32 / 1000.0


class VehicleClock:
    """The control clock: vehicle time (s) from ATTITUDE stamps that one packet cannot move.

    A stamp is accepted when it is newer than the last accepted one and at most
    ``tolerance_s`` ahead of the prediction: the last accepted stamp plus the wall time
    since it arrived (realtime), or plus one control period (lockstep, where the vehicle
    advances one period per command). Stamps at or before the last one are ``STALE``;
    stamps further ahead are ``QUARANTINED``. Either kind may be the first of a new time
    base (a vehicle reboot, a jump): it is adopted (``REBOOT``) only when
    ``reboot_samples`` consecutive non-accepted samples agree with each other (each newer
    than the one before and within the same prediction of it) and, in realtime, span at
    least half their nominal duration of wall time, so one burst sent at once is not a
    reboot. Any accepted sample ends such a candidate.

    ``time_boot_ms`` wraps at 2^32 ms: a stamp that is about 2^32 ms behind the clock is
    unwrapped (:data:`BOOT_MS_WRAP_S` added) before it is judged, so a vehicle running
    past 49.7 days, or a forged stamp near 2^32, cannot blind the daemon.

    Until the vehicle says whether it runs in lockstep (``lockstep`` None), a stamp is
    accepted under either prediction.

    Position and ESC stamps never move this clock; :meth:`belongs` tells whether such a
    stamp fits it.
    """

    def __init__(self, period_s: float = 0.005, tolerance_s: float = 0.1,
                 reboot_samples: int = 10) -> None:
        self.period_s = period_s
        self.tolerance_s = tolerance_s
        self.reboot_samples = reboot_samples
        self.lockstep: bool | None = None
        self.now_s: float | None = None
        self.restarts = 0
        self.last_wall_s = 0.0
        self._wrap_s = 0.0  # whole wraps of time_boot_ms added to the stamps
        self._candidate: list[tuple[float, float]] = []  # (t_s, wall_s) of a new base

    def predicted_s(self, wall_s: float) -> float:
        """The newest vehicle time an honest vehicle can have sent by ``wall_s``."""
        now = self.now_s if self.now_s is not None else 0.0
        return now + self._allowance(wall_s - self.last_wall_s)

    def _allowance(self, wall_elapsed_s: float) -> float:
        if self.lockstep is True:
            return self.period_s
        if self.lockstep is False:
            return max(wall_elapsed_s, 0.0)
        return max(wall_elapsed_s, self.period_s)

    def offer(self, t_s: float, wall_s: float, wraps: bool = True) -> tuple[ClockVerdict, float]:
        """Judge one ATTITUDE stamp ``t_s`` (s) that arrived at wall time ``wall_s``.

        Returns the verdict and the (unwrapped) vehicle time of the stamp; the clock
        moves only for ``ACCEPTED`` and ``REBOOT``.
        """
        now = self.now_s
        if now is None:
            self._accept(t_s, wall_s)
            return ClockVerdict.ACCEPTED, t_s
        t = self.unwrap(t_s) if wraps else t_s
        if now < t <= now + self._allowance(wall_s - self.last_wall_s) + self.tolerance_s:
            if wraps:
                self._wrap_s = t - t_s
            self._accept(t, wall_s)
            return ClockVerdict.ACCEPTED, t
        verdict = ClockVerdict.STALE if t <= now else ClockVerdict.QUARANTINED
        if self._candidate_agrees(t_s, wall_s):
            self._candidate.append((t_s, wall_s))
        else:
            self._candidate = [(t_s, wall_s)]
        if len(self._candidate) >= self.reboot_samples and self._candidate_spans():
            self.restarts += 1
            self._wrap_s = 0.0
            self._accept(t_s, wall_s)
            return ClockVerdict.REBOOT, t_s
        return verdict, t

    def _candidate_agrees(self, t_s: float, wall_s: float) -> bool:
        if not self._candidate:
            return False
        t0, w0 = self._candidate[-1]
        return t0 < t_s <= t0 + self._allowance(wall_s - w0) + self.tolerance_s

    def _candidate_spans(self) -> bool:
        if self.lockstep is True:
            return True
        wall = self._candidate[-1][1] - self._candidate[0][1]
        return wall >= 0.5 * (len(self._candidate) - 1) * self.period_s

    def _accept(self, t_s: float, wall_s: float) -> None:
        self.now_s = t_s
        self.last_wall_s = wall_s
        self._candidate = []

    def unwrap(self, t_s: float) -> float:
        """A ``time_boot_ms`` stamp (s) on the clock's time base (wraps of 2^32 ms added)."""
        t = t_s + self._wrap_s
        if self.now_s is not None and self.now_s - t > 0.5 * BOOT_MS_WRAP_S:
            t += BOOT_MS_WRAP_S
        return t

    def belongs(self, t_s: float, wall_s: float, max_age_s: float) -> bool:
        """True if a position or ESC stamp ``t_s`` (already on the clock's time base)
        fits the control clock: not ahead of the prediction by more than the tolerance,
        not older than ``max_age_s``. True before the first ATTITUDE (nothing to compare)."""
        now = self.now_s
        if now is None:
            return True
        return now - max_age_s <= t_s <= self.predicted_s(wall_s) + self.tolerance_s
