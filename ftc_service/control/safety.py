"""The daemon's safe command when a control period fails (an exception in the core).

An exception inside :meth:`ftc_service.control.core.FlightCore.step` must not end the daemon nor
leave the vehicle without commands. :class:`SafeCommand` answers such a period with the
last good command for at most :data:`HOLD_PERIODS` consecutive failed periods (a
one-off error costs nothing), then with the best-effort hover law of the current
failed set: the prioritised bounded least-squares allocation of the hover wrench
[m g, 0, 0, 0] (thrust first, then roll and pitch, then yaw). Those hover commands are
computed for every fault set once, at start, so a failed period runs no solver.
"""

from __future__ import annotations

import itertools

import numpy as np

from mixers.airframe import Airframe
from mixers.bank import LawBank
from mixers.problem import AllocationProblem
from mixers.qp import QPSolver
from mixers.errors import TableError
from mixers.table import MixerTable

__all__ = ["HOLD_PERIODS", "SafeCommand"]

#: Consecutive failed periods that repeat the last good command before the hover law.
HOLD_PERIODS = 3


class SafeCommand:
    """Last good command, then the best-effort hover law of the failed set.

    Parameters
    ----------
    airframe:
        The vehicle.
    table:
        Its mixer table; where it stores a set's minimum-energy hover thrusts those are
        used, the other sets are solved here (prioritised allocation). About 0.13 s for
        the 256 fault sets of an octorotor.
    laws:
        The core's prebuilt allocators (:class:`mixers.bank.LawBank`, ``FlightCore.laws``):
        their hover commands, computed the same way at start, are taken instead, so the
        daemon's start-up does not solve them twice.
    """

    def __init__(self, airframe: Airframe, table: MixerTable | None = None,
                 laws: LawBank | None = None) -> None:
        t_max = airframe.max_thrust_n
        n_motors = airframe.n_motors
        self._hover: dict[tuple[int, ...], np.ndarray] = {}
        self.last_good: np.ndarray = np.zeros(n_motors)
        self.failed_periods = 0
        self._laws = laws
        if laws is not None:  # looked up there when first needed (a bank built in parts)
            return
        for n in range(n_motors + 1):
            for failed in itertools.combinations(range(1, n_motors + 1), n):
                entry = None
                if table is not None and len(failed) < n_motors:
                    try:
                        entry = table.entry(failed)
                    except TableError:  # a set the table does not hold
                        entry = None
                if entry is not None and entry.hover_thrust_n is not None:
                    u = np.asarray(entry.hover_thrust_n, dtype=float)
                else:
                    p = AllocationProblem.of(airframe, failed)
                    u = QPSolver(p.B, p.lo, p.hi, p.scale, "daqp").prioritised(p.hover)
                self._hover[failed] = np.clip(u / t_max, 0.0, 1.0)

    def good(self, controls: np.ndarray) -> None:
        """A period succeeded with ``controls``: remember them, end a failed run."""
        self.last_good = controls
        self.failed_periods = 0

    def hover(self, failed: tuple[int, ...]) -> np.ndarray:
        """The best-effort hover command (n,) of the failed set (1-based motors)."""
        if self._laws is not None:
            return self._laws.hover_commands(failed).copy()
        return self._hover[tuple(sorted(failed))].copy()

    def command(self, failed: tuple[int, ...]) -> np.ndarray:
        """The command of one failed period (counts it)."""
        self.failed_periods += 1
        if self.failed_periods <= HOLD_PERIODS:
            return self.last_good.copy()
        return self.hover(failed)
