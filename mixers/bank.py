"""Prebuilt runtime allocators for every fault set, so nothing is built in flight.

A switch of mixer must not solve, import or set up anything inside a control period
(building one allocator takes 0.1-0.2 ms, a fault set missing from the table a solver
run and the import of scipy and clarabel: 0.25-1 s). :class:`LawBank` builds, at start,
every allocator the supervisor can switch to:

- the *primary* allocator (kind ``table`` or ``qp``) of every fault set that has a
  runtime law (status ``controllable`` or ``yaw_sacrificed``);
- the ``best_effort`` allocator of every one of the 256 subsets of the eight motors
  (the emergency path: sets without a law, and sets whose stuck rotors cannot be
  balanced), together with its best-effort hover commands.

Each set's primary and best-effort allocators share one :class:`mixers.qp.QPSolver`
(the same daqp workspace). After building, every primary allocator is called at hover
and with a saturating request (its first exact solve), the best-effort hover commands
are taken from the table where hover is attainable (the minimum-energy hover, which is
what best effort gives there) and solved elsewhere, and the prioritised stages run once,
so each code path (numpy's kernels, daqp's first solve) has run before the first control
period.

The table must hold every set of 0-7 failed motors (the shipped tables do); a set it
lacks is solved here, at start, with a warning. All eight motors failed is not a table
entry: it is ``uncontrollable`` with zero commands, and needs no solver.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from functools import lru_cache
from itertools import combinations

import numpy as np

from mixers.arrays import FloatArray
from mixers.airframe import Airframe
from mixers.allocators import (Allocator, BestEffortAllocator, QPAllocator, TableAllocator)
from mixers.effectiveness import hover_wrench
from mixers.errors import AllocationError
from mixers.faultset import FaultSet, validate_fault_set
from mixers.problem import AllocationProblem
from mixers.qp import DEFAULT_SOLVER, QPSolver
from mixers.table import MixerTable, TableEntry, TableStatus, build_entry

__all__ = ["LawBank", "PRIMARY_KINDS", "law_bank"]

log = logging.getLogger(__name__)

#: Allocator kinds a bank can use for the sets that have a law.
PRIMARY_KINDS = ("table", "qp")


def _all_failed_entry(airframe: Airframe) -> TableEntry:
    """Every motor failed: nothing can be attained; the hover wrench is ``m g`` away."""
    w = -float(airframe.weight_n)
    return TableEntry(tuple(range(1, airframe.n_motors + 1)), TableStatus.UNCONTROLLABLE, None, None, w, w, None)


class LawBank:
    """Every allocator of one airframe and table, built once (see the module docstring).

    Parameters
    ----------
    airframe, table
        The vehicle and its offline table (TableError if built for another airframe).
    kind
        The primary allocator kind, one of :data:`PRIMARY_KINDS`.
    solver
        QP solver of the primary allocators (:data:`mixers.qp.SOLVERS`); the
        best-effort allocators always use daqp.
    first
        Build only these fault sets now (each warmed up as above) and the others
        later: :meth:`build_pending` a few at a time (the daemon, between control
        periods after its first command, so a restart commands sooner), or on first
        use. None (the default): every set now.
    """

    def __init__(self, airframe: Airframe, table: MixerTable, kind: str = "table",
                 solver: str | None = None, *, first: Iterable[Iterable[int]] | None = None) -> None:
        if kind not in PRIMARY_KINDS:
            raise AllocationError(f"unknown primary allocator {kind!r}; choose one of {', '.join(PRIMARY_KINDS)}")
        table.check_airframe(airframe)
        self.airframe = airframe
        self.table = table
        self.kind = kind
        solver = solver or DEFAULT_SOLVER
        n = airframe.n_motors
        self._entries: dict[FaultSet, TableEntry] = {}
        self._primary: dict[FaultSet, Allocator] = {}
        self._best_effort: dict[FaultSet, BestEffortAllocator] = {}
        self._hover_commands: dict[FaultSet, FloatArray] = {}
        self._solver = solver
        self._pending: list[FaultSet] = []
        if first is not None:
            self._pending = [frozenset(c) for k in range(n + 1)
                             for c in combinations(range(1, n + 1), k)]
            for failed in first:
                self._ensure(frozenset(failed))
            return
        missing = []
        for k in range(n + 1):
            for combo in combinations(range(1, n + 1), k):
                fs = frozenset(combo)
                if fs in table:
                    entry = table.entry(fs)
                elif len(fs) == n:
                    entry = _all_failed_entry(airframe)
                else:
                    missing.append(sorted(fs))
                    entry = build_entry(airframe, fs)
                self._add(fs, entry, solver)
        if missing:
            log.warning("mixer table of %r lacks %d fault sets (solved at start); rebuild it with "
                        "`ftc mixers build --max-failed 7`", airframe.name, len(missing))
        self._warm_up()

    def _add(self, fs: FaultSet, entry: TableEntry, solver: str) -> None:
        problem = AllocationProblem.of(self.airframe, fs)
        # the min-energy workspace is needed only where a primary law may saturate
        best_qp = QPSolver(problem.B, problem.lo, problem.hi, problem.scale, "daqp",
                           prioritised_only=entry.law is None)
        self._entries[fs] = entry
        self._best_effort[fs] = BestEffortAllocator(self.airframe, entry, problem=problem, qp=best_qp)
        if entry.law is None:
            return
        qp = best_qp if solver == "daqp" else QPSolver(problem.B, problem.lo, problem.hi, problem.scale, solver)
        if self.kind == "table":
            self._primary[fs] = TableAllocator(self.airframe, entry, solver, problem=problem, qp=qp)
        else:
            self._primary[fs] = QPAllocator(self.airframe, entry, solver, problem=problem, qp=qp)

    def _warm_up(self) -> None:
        """Run every allocator's code paths once: at hover, and saturated (exact solve)."""
        hover = hover_wrench(self.airframe)
        hard = hover * 3.0 + np.array([0.0, 0.5, -0.5, 0.2])
        t_max = self.airframe.max_thrust_n
        for fs, alloc in self._best_effort.items():
            stored = self._entries[fs].hover_thrust_n
            if stored is not None:  # attainable: best effort is the stored minimum-energy hover
                commands = np.clip(stored / t_max, 0.0, 1.0)
            else:
                commands = alloc.allocate(hover)
            commands.setflags(write=False)
            self._hover_commands[fs] = commands
        nominal = self._best_effort[frozenset()]
        nominal.allocate(hover)  # the three daqp stages once (the first call costs ~4x a later one)
        nominal.allocate(hard)   # and the saturated branch
        for primary in self._primary.values():
            primary.allocate(hover)
            primary.allocate(hard)

    # ----- a bank built in parts (``first``) ------------------------------------------
    def _ensure(self, fs: FaultSet) -> FaultSet:
        """Build ``fs`` now if it is still pending: its allocators, then their warm-up in
        the order :meth:`_warm_up` runs them on the set's own solver workspace."""
        if fs in self._entries:
            return fs
        self._pending.remove(fs)
        table, airframe = self.table, self.airframe
        if fs in table:
            entry = table.entry(fs)
        elif len(fs) == self.airframe.n_motors:
            entry = _all_failed_entry(airframe)
        else:
            log.warning("mixer table of %r lacks fault set %s (solved now)", airframe.name, sorted(fs))
            entry = build_entry(airframe, fs)
        self._add(fs, entry, self._solver)
        hover = hover_wrench(airframe)
        hard = hover * 3.0 + np.array([0.0, 0.5, -0.5, 0.2])
        alloc = self._best_effort[fs]
        stored = entry.hover_thrust_n
        commands = np.clip(stored / airframe.max_thrust_n, 0.0, 1.0) if stored is not None else alloc.allocate(hover)
        commands.setflags(write=False)
        self._hover_commands[fs] = commands
        if not fs:
            alloc.allocate(hover)
            alloc.allocate(hard)
        primary = self._primary.get(fs)
        if primary is not None:
            primary.allocate(hover)
            primary.allocate(hard)
        return fs

    @property
    def pending(self) -> int:
        """Fault sets not built yet (0 for a bank built whole)."""
        return len(self._pending)

    def build_pending(self, max_sets: int = 1) -> int:
        """Build up to ``max_sets`` of the sets still pending; how many are left."""
        for fs in self._pending[:max_sets]:
            self._ensure(fs)
        return len(self._pending)

    def __len__(self) -> int:
        return len(self._entries) + len(self._pending)

    def entry(self, failed: Iterable[int]) -> TableEntry:
        """The table entry of any subset of the motors (all eight: ``uncontrollable``)."""
        return self._entries[self._ensure(validate_fault_set(failed, self.airframe.n_motors))]

    def primary(self, failed: Iterable[int]) -> Allocator:
        """The prebuilt ``kind`` allocator of a set with a law (AllocationError otherwise)."""
        fs = self._ensure(validate_fault_set(failed, self.airframe.n_motors))
        try:
            return self._primary[fs]
        except KeyError:
            raise AllocationError(f"no mixer law for failed motors {sorted(fs)} "
                                  f"(status {self._entries[fs].status})") from None

    def best_effort(self, failed: Iterable[int]) -> BestEffortAllocator:
        """The prebuilt ``best_effort`` allocator of any subset of the motors."""
        return self._best_effort[self._ensure(validate_fault_set(failed, self.airframe.n_motors))]

    def allocator(self, failed: Iterable[int], emergency: bool) -> Allocator:
        """What a switch to ``failed`` uses: best effort in an emergency, else the primary."""
        return self.best_effort(failed) if emergency else self.primary(failed)

    def hover_commands(self, failed: Iterable[int]) -> FloatArray:
        """Best-effort normalised commands (8,) of the hover wrench for ``failed``, computed
        at start (read-only): thrust first, then roll and pitch, then yaw. Where hover is
        attainable that is the table's minimum-energy hover (``hover_thrust_n``, stored
        exactly); elsewhere the prioritised solve's answer."""
        return self._hover_commands[self._ensure(validate_fault_set(failed, self.airframe.n_motors))]


@lru_cache(maxsize=4)
def law_bank(airframe: Airframe, table: MixerTable, kind: str = "table", solver: str | None = None) -> LawBank:
    """The :class:`LawBank` of an airframe and table object, built once per process.

    Allocators hold no flight state, so cores of one process (tests, benchmarks) share it.
    """
    return LawBank(airframe, table, kind, solver)
