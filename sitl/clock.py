"""The SITL vehicle's clock: the control period, the realtime schedule of plant steps
against the wall clock, the wall-clock timers of the loop and the time per lockstep
command (part of :class:`sitl.endpoint.VehicleEndpoint`).

In realtime the plant steps by one control period whenever the wall clock has moved on
by one since the schedule's start; ``max_lag_ns`` is how late a step ran at worst and a
step more than one period late is counted (``late_steps``). The first step loads the
plant's compiled kernels, so the schedule starts after it; 200 steps behind (a stalled
machine), the schedule starts again from now instead of racing to catch up.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from sitl.plant import Plant

__all__ = ["SitlClock", "RTT_WINDOW"]

RTT_WINDOW = 4096  # lockstep step times kept for the median and p99


class SitlClock:
    """Control period, realtime schedule, loop timers and lockstep step times.

    Parameters
    ----------
    plant
        The plant whose simulated time the schedule follows.
    step
        Advances the plant by one control period (and sends what fell due).
    wall
        Wall clock (s, monotonic); tests give a manual one.
    period_ns
        The control period (simulated ns per lockstep command and realtime step).
    counters
        The endpoint's counters (``late_steps`` is counted here).
    """

    def __init__(self, plant: Plant, step: Callable[[], None], wall: Callable[[], float], period_ns: int,
                 counters: dict[str, int]) -> None:
        self.plant = plant
        self._step = step
        self.now = wall
        self.period_ns = period_ns
        self.counters = counters
        self.max_lag_ns = 0
        self._realtime_started = False
        self._wall0 = wall()
        self._sim0_ns = round(plant.t_s * 1e9)
        self.next_heartbeat = 0.0
        self._next_housekeeping = 0.0
        self._rtt_ns = np.zeros(RTT_WINDOW, dtype=np.int64)
        self._rtt_count = 0

    def start(self) -> float:
        """Start the schedule at the plant's time now; the wall time."""
        self._wall0 = self.now()
        self._sim0_ns = round(self.plant.t_s * 1e9)
        return self._wall0

    def period_index(self) -> int:
        """Number of the control period the plant is in."""
        return round(self.plant.t_s * 1e9) // self.period_ns

    def housekeeping_due(self, now: float) -> bool:
        """True every 0.05 s of wall time."""
        if now < self._next_housekeeping:
            return False
        self._next_housekeeping = now + 0.05
        return True

    def heartbeat_due(self, now: float) -> bool:
        """True once a second of wall time."""
        if now < self.next_heartbeat:
            return False
        self.next_heartbeat = now + 1.0
        return True

    def realtime_steps(self, now: float) -> float:
        """Advance the plant to the wall clock; return seconds until the next step is due."""
        target_ns = self._sim0_ns + round((now - self._wall0) * 1e9)
        sim_ns = round(self.plant.t_s * 1e9)
        steps = 0
        while sim_ns + self.period_ns <= target_ns and steps < 200:
            lag_ns = target_ns - (sim_ns + self.period_ns)  # how late this step runs
            if self._realtime_started:
                if lag_ns > self.max_lag_ns:
                    self.max_lag_ns = lag_ns
                if lag_ns > self.period_ns:
                    self.counters["late_steps"] += 1
            self._step()
            sim_ns = round(self.plant.t_s * 1e9)
            steps += 1
            if not self._realtime_started:
                # the first step loads the plant's compiled kernels (up to a second): the
                # wall-clock schedule starts after it, instead of racing to catch up
                self._realtime_started = True
                now = self.now()
                self._wall0 = now - (sim_ns - self._sim0_ns) * 1e-9
                return self.period_ns * 1e-9
        if steps == 200:  # far behind (machine stalled): resynchronise instead of racing
            self._wall0 = now
            self._sim0_ns = sim_ns
        return max(0.0, (sim_ns + self.period_ns - target_ns) * 1e-9)

    def record_step(self, t0_ns: int) -> None:
        """One lockstep step's SITL-side time, receive (``t0_ns``) to last send."""
        self._rtt_ns[self._rtt_count % RTT_WINDOW] = time.perf_counter_ns() - t0_ns
        self._rtt_count += 1

    def roundtrip_stats_us(self) -> tuple[float, float]:
        """Median and p99 of the SITL-side time per lockstep command (us), last 4096."""
        n = min(self._rtt_count, RTT_WINDOW)
        if n == 0:
            return 0.0, 0.0
        window = self._rtt_ns[:n] / 1e3
        return float(np.median(window)), float(np.percentile(window, 99))
