"""The clock seam: vehicle time from message stamps, wall time only where needed.

The control loop runs on vehicle time (:class:`VehicleClock`, fed from ATTITUDE's
``time_boot_ms`` and the like), so a lockstep run is deterministic whatever the host's
speed. Wall time (:class:`SystemClock`) serves only what the vehicle cannot time:
the heartbeat period, the telemetry-loss timeout and the flight log's timestamps.
Tests replace it by :class:`ManualClock`, whose time moves only when told to.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Protocol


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


class VehicleClock:
    """Vehicle time (s since the plant started), from the newest message stamp.

    Stamps only move time forward; a stamp more than ``restart_s`` behind the newest
    one means the vehicle restarted, and the clock follows it (``restarts`` counts).
    """

    def __init__(self, restart_s: float = 1.0) -> None:
        self.now_s: float | None = None
        self.restarts = 0
        self._restart_s = restart_s

    def update(self, t_s: float) -> float:
        """Take a message stamp; return the vehicle time now (s)."""
        now = self.now_s
        if now is None or t_s >= now:
            self.now_s = t_s
        elif now - t_s > self._restart_s:
            self.restarts += 1
            self.now_s = t_s
        return self.now_s
