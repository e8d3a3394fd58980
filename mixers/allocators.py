"""Runtime allocators: a wrench in, eight normalised motor commands out.

Every allocator is built for one airframe and one fault set and has the same call::

    c = allocator.allocate(wrench)   # [thrust N, roll N m, pitch N m, yaw N m] -> (8,)

where ``c_i = T_i / airframe.max_thrust_n`` lies in [0, 1] (failed motors get 0).
Kinds (:func:`make_allocator`):

``table``
    The offline law of :mod:`mixers.table`: one matrix-vector product and a bounds
    check. If the result leaves the bounds, the request is solved exactly as ``qp``
    does, so the wrench is met whenever it is attainable. For ``yaw_sacrificed`` sets,
    thrust, roll and pitch follow the law and yaw moves along the stored yaw direction
    as far as the bounds allow. Only sets with a law (``controllable``,
    ``yaw_sacrificed``) are accepted.
``qp``
    min 1/2 T'T s.t. B T = v within bounds, solved each call (solver selectable, see
    :data:`mixers.qp.SOLVERS`); any fault set.
``best_effort``
    The prioritised bounded least squares of :meth:`mixers.qp.QPSolver.prioritised`
    for any fault set: thrust first, then roll and pitch, then yaw, then minimum
    energy. Equal to ``qp`` where the request is attainable.
``paper``
    The literal scaling of the paper: equation (19) times the ratios of equation (20)
    and Tables II-IV (extended by symmetry), clipped to the bounds. For reproducing the
    paper only; it does not keep the moments right away from hover.

Requests outside the attainable set degrade in the same order for ``table``, ``qp``
and ``best_effort``: yaw is given up first, then roll and pitch, thrust last.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable

import numpy as np

from mixers.arrays import FloatArray
from mixers.airframe import Airframe
from mixers.errors import AllocationError
from mixers.faultset import validate_fault_set
from mixers.problem import AllocationProblem
from mixers.qp import DEFAULT_SOLVER, QPSolver
from mixers.table import MixerTable, TableEntry, build_entry, default_table

__all__ = [
    "Allocator", "BestEffortAllocator", "PaperAllocator", "QPAllocator", "TableAllocator",
    "entry_for", "make_allocator", "KINDS",
]

KINDS = ("table", "qp", "best_effort", "paper")


class Allocator(ABC):
    """Common interface of the allocators.

    Attributes
    ----------
    kind : "table" | "qp" | "best_effort" | "paper".
    failed : sorted failed motors (1-based).
    status : the fault set's status in the table (see :data:`mixers.table.STATUSES`).
    entry : the fault set's :class:`~mixers.table.TableEntry`.
    """

    kind: str

    def __init__(self, airframe: Airframe, entry: TableEntry,
                 problem: AllocationProblem | None = None) -> None:
        self.airframe = airframe
        self.entry = entry
        self.failed = entry.failed
        self.status = entry.status
        self.problem = problem if problem is not None else AllocationProblem.of(airframe, entry.failed)
        self._t_max = airframe.max_thrust_n

    @abstractmethod
    def allocate(self, wrench: FloatArray) -> FloatArray:
        """Normalised commands (n,) in [0, 1] for the wrench [N, N m, N m, N m]."""

    def thrusts(self, commands: FloatArray) -> FloatArray:
        """Rotor thrusts (N) of normalised commands."""
        return np.asarray(commands) * self._t_max

    def wrench_of(self, commands: FloatArray) -> FloatArray:
        """The wrench B T that ``commands`` produce (model of this fault set)."""
        return self.problem.B @ self.thrusts(commands)

    def _normalise(self, u: FloatArray) -> FloatArray:
        return np.clip(u / self._t_max, 0.0, 1.0)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} failed={list(self.failed)} status={self.status}>"


class QPAllocator(Allocator):
    """Online minimum-energy QP (the paper's problem (18) for any wrench), then fallback."""

    kind = "qp"

    def __init__(self, airframe: Airframe, entry: TableEntry, solver: str | None = None, *,
                 problem: AllocationProblem | None = None, qp: QPSolver | None = None) -> None:
        super().__init__(airframe, entry, problem)
        p = self.problem
        self.solver = solver or DEFAULT_SOLVER
        self._qp = qp if qp is not None else QPSolver(p.B, p.lo, p.hi, p.scale, self.solver)

    def allocate(self, wrench: FloatArray) -> FloatArray:
        u = self._qp.min_energy(wrench)
        if u is None:
            u = self._qp.prioritised(wrench)
        return self._normalise(u)


class BestEffortAllocator(Allocator):
    """Prioritised bounded least squares (thrust > roll/pitch > yaw), any fault set."""

    kind = "best_effort"

    def __init__(self, airframe: Airframe, entry: TableEntry, *,
                 problem: AllocationProblem | None = None, qp: QPSolver | None = None) -> None:
        super().__init__(airframe, entry, problem)
        p = self.problem
        self._qp = qp if qp is not None else QPSolver(p.B, p.lo, p.hi, p.scale, "daqp", prioritised_only=True)

    def allocate(self, wrench: FloatArray) -> FloatArray:
        return self._normalise(self._qp.prioritised(wrench))


class TableAllocator(Allocator):
    """The stored affine law, exact QP when it saturates."""

    kind = "table"

    def __init__(self, airframe: Airframe, entry: TableEntry, solver: str | None = None, *,
                 problem: AllocationProblem | None = None, qp: QPSolver | None = None) -> None:
        if entry.law is None:
            raise AllocationError(
                f"no mixer law for failed motors {list(entry.failed)} (status {entry.status}): "
                "hover is not controllable; use the 'best_effort' allocator to descend"
            )
        super().__init__(airframe, entry, problem)
        p = self.problem
        law = entry.law
        self._qp = qp if qp is not None else QPSolver(p.B, p.lo, p.hi, p.scale, solver or DEFAULT_SOLVER)
        t = self._t_max
        ncols = law.M.shape[1]
        # c = (u0 - M v0 + M v) / T_max, folded into one offset and one matrix
        self._M = np.ascontiguousarray(law.M / t)
        self._c = (law.u0_n - law.M @ law.v0[:ncols]) / t
        self._lo_n = p.lo / t
        self._hi_n = p.hi / t
        self._scalar_bounds = bool(np.all(p.lo == 0.0))
        self._hi_max = float(self._hi_n.max(initial=0.0))
        self._yaw = ncols == 3
        if self._yaw:
            yd = law.yaw_direction_n if law.yaw_direction_n is not None else np.zeros(airframe.n_motors)
            self._yaw_row = p.B[3] * t  # yaw torque per unit of normalised command
            nz = np.abs(yd) > 1e-12 * max(1.0, float(np.abs(yd).max(initial=0.0)))
            self._yaw_idx = np.flatnonzero(nz)
            self._yaw_dir = yd[nz] / t
            self._yaw_full = yd / t

        # the hot path, chosen once: no branch on the set's kind per call
        if self._yaw:
            self.allocate = self._allocate_yaw_sacrificed  # type: ignore[method-assign]
        elif self._scalar_bounds:
            self.allocate = self._allocate_zero_min  # type: ignore[method-assign]

    def allocate(self, wrench: FloatArray) -> FloatArray:
        c = self._M @ wrench
        c += self._c
        if ((c >= self._lo_n) & (c <= self._hi_n)).all():
            return c
        return self._exact(wrench)

    def _allocate_zero_min(self, wrench: FloatArray) -> FloatArray:
        # rotors' lower bound is 0 (failed rows are exactly 0): check with two builtin
        # reductions over a list, cheaper than numpy's for eight numbers
        c: FloatArray = self._M @ wrench
        c += self._c
        values = c.tolist()
        if min(values) >= 0.0 and max(values) <= self._hi_max:
            return c
        return self._exact(wrench)

    def _exact(self, wrench: FloatArray) -> FloatArray:
        u = self._qp.min_energy(wrench)
        if u is None:
            u = self._qp.prioritised(wrench)
        return self._normalise(u)

    def _allocate_yaw_sacrificed(self, wrench: FloatArray) -> FloatArray:
        w: FloatArray = np.asarray(wrench, dtype=np.float64)
        c = self._c + self._M @ w[:3]
        if not ((c >= self._lo_n) & (c <= self._hi_n)).all():
            return self._exact(wrench)
        if self._yaw_idx.size == 0:
            return c
        # move along the yaw direction as far towards the requested yaw as bounds allow;
        # if the bounds stop it short, the exact solve finds the closest attainable yaw
        need = float(w[3] - self._yaw_row @ c)
        d = self._yaw_dir
        base = c[self._yaw_idx]
        up = (self._hi_n[self._yaw_idx] - base) / d
        down = (self._lo_n[self._yaw_idx] - base) / d
        if not np.minimum(up, down).max() <= need <= np.maximum(up, down).min():
            return self._exact(wrench)
        return c + need * self._yaw_full


class PaperAllocator(Allocator):
    """Equation (19) scaled by the paper's ratios for this fault set."""

    kind = "paper"

    def __init__(self, airframe: Airframe, entry: TableEntry) -> None:
        from mixers.paper import paper_law

        super().__init__(airframe, entry)
        self._M = paper_law(airframe, entry.failed) / self._t_max
        self._hi_n = self.problem.hi / self._t_max

    def allocate(self, wrench: FloatArray) -> FloatArray:
        return np.clip(self._M @ wrench, 0.0, self._hi_n)


def entry_for(airframe: Airframe, failed: Iterable[int], table: MixerTable | None = None) -> TableEntry:
    """The table entry of a fault set: from ``table`` (default: :func:`default_table`),
    computed on the fly for sets the table does not hold (more than four failures)."""
    fs = validate_fault_set(failed, airframe.n_motors)
    tbl = table if table is not None else default_table(airframe)
    if table is not None:
        tbl.check_airframe(airframe)
    if fs in tbl:
        return tbl.entry(fs)
    return build_entry(airframe, fs)


def make_allocator(kind: str, airframe: Airframe, failed: Iterable[int] = (),
                   table: MixerTable | None = None, solver: str | None = None) -> Allocator:
    """Build an allocator of ``kind`` for ``airframe`` with motors ``failed`` (1-based).

    Parameters
    ----------
    kind : one of :data:`KINDS`.
    table : the mixer table to take the law and status from (default:
        :func:`mixers.table.default_table`); TableError if built for another airframe.
    solver : QP solver of ``qp`` (and of the saturation branch of ``table``), one of
        :data:`mixers.qp.SOLVERS`; default :data:`mixers.qp.DEFAULT_SOLVER`.

    Raises
    ------
    AllocationError for an unknown kind or solver, for ``table`` on a set without a law,
    for ``paper`` on a set the paper has no solution for; FaultSetError for bad motors.
    """
    if kind not in KINDS:
        raise AllocationError(f"unknown allocator {kind!r}; choose one of {', '.join(KINDS)}")
    entry = entry_for(airframe, failed, table)
    if kind == "table":
        return TableAllocator(airframe, entry, solver)
    if kind == "qp":
        return QPAllocator(airframe, entry, solver)
    if kind == "best_effort":
        return BestEffortAllocator(airframe, entry)
    return PaperAllocator(airframe, entry)
