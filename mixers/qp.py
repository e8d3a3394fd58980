"""Constrained allocation solves: minimum energy, exact hover points, prioritised fallback.

All problems here share one shape: eight rotor thrusts ``T`` (N) with box bounds
``lo <= T <= hi`` (a failed motor has ``lo = hi = 0`` and is left out of the problem),
and a wrench ``B T`` compared with a requested ``v``. Three entry points:

- :func:`hover_point` solves min 1/2 T'T s.t. B T = v, bounds (equation 18) offline with
  qpsolvers and clarabel, then *polishes* the result on its active set so that the
  stored numbers are exact to rounding (1.5 F is stored as 1.5 F, not 1.4999999 F);
- :class:`QPSolver` solves the same problem online, for one fault set, with one of
  :data:`SOLVERS`;
- :meth:`QPSolver.prioritised` is the fallback for requests outside the attainable set:
  thrust first, then roll and pitch, then yaw (each stage keeps the previous ones).

Solver names: ``"daqp"`` and ``"quadprog"`` call the solver package directly (no
per-call conversion); ``"clarabel"`` and ``"qpsolvers:<name>"`` go through
:func:`qpsolvers.solve_qp`.
"""

from __future__ import annotations

import warnings
from typing import cast

import daqp
import numpy as np

from mixers.arrays import FloatArray
from mixers.errors import AllocationError

__all__ = ["QPSolver", "hover_point", "linear_range", "polish", "DEFAULT_SOLVER", "SOLVERS"]

SOLVERS = ("daqp", "quadprog", "clarabel", "qpsolvers:daqp", "qpsolvers:quadprog")
#: The default online solver: the fastest accurate one in ``ftc bench allocation``.
DEFAULT_SOLVER = "daqp"

_DAQP_EQ = 5  # daqp "sense" flag of an equality constraint
#: The prioritised fallback shrinks a moment request beyond this many times the largest
#: moment the bounds allow (per group: roll/pitch, yaw) to that size, keeping its direction.
REQUEST_BOUND = 10.0


#: Interior-point tolerances tighter than clarabel's defaults (1e-8), so that its
#: answers agree with the active-set solvers to 1e-9 N.
_CLARABEL_SETTINGS: dict[str, float] = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12}


def _qpsolvers_solve(H: FloatArray, f: FloatArray, A: FloatArray, b: FloatArray, lo: FloatArray,
                     hi: FloatArray, name: str) -> FloatArray | None:
    import qpsolvers

    extra: dict[str, float] = _CLARABEL_SETTINGS if name == "clarabel" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # clarabel's dense -> sparse conversion notice
        # solver settings travel as keyword arguments, which solve_qp's signature types
        # as its own parameters
        return qpsolvers.solve_qp(H, f, A=A, b=b, lb=lo, ub=hi, solver=name,
                                  **extra)  # type: ignore[arg-type]


def polish(B: FloatArray, v: FloatArray, lo: FloatArray, hi: FloatArray, u: FloatArray,
           tol: float) -> FloatArray | None:
    """Exact minimum-energy point on the active set of an approximate solution ``u``.

    Motors within ``tol`` of a bound are fixed at it; the others take the minimum-norm
    solution of the remaining equations. The result is accepted if it meets the
    equality and the bounds within ``tol`` and its energy is no higher than that of
    ``u`` (so it is the optimum to the accuracy of ``u``); otherwise ``None``.
    """
    at_lo = np.abs(u - lo) <= tol
    at_hi = (np.abs(u - hi) <= tol) & ~at_lo
    free = ~(at_lo | at_hi)
    x = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
    rhs = v - B @ x
    if free.any():
        Bf = B[:, free]
        x[free] = np.linalg.pinv(Bf) @ rhs
    if np.abs(B @ x - v).max() > tol or (x < lo - tol).any() or (x > hi + tol).any():
        return None
    if x @ x > u @ u + tol * max(1.0, float(np.abs(u).sum())):
        return None
    return np.clip(x, lo, hi)


def hover_point(B: FloatArray, v: FloatArray, lo: FloatArray, hi: FloatArray,
                tol: float) -> FloatArray | None:
    """min 1/2 T'T s.t. B T = v, lo <= T <= hi, via qpsolvers + clarabel, polished.

    Parameters
    ----------
    B : (m, n) effectiveness rows (any subset of thrust, roll, pitch, yaw).
    v : (m,) requested wrench.
    lo, hi : (n,) bounds (N); equal bounds fix a motor (failed: 0, 0).
    tol : absolute tolerance (N) for active bounds and the equality.

    Returns
    -------
    The solution (n,) in N, or ``None`` if the problem is infeasible.
    """
    fixed = hi - lo <= tol
    free = ~fixed
    x = lo.copy()
    if free.any():
        sol = _qpsolvers_solve(np.eye(int(free.sum())), np.zeros(int(free.sum())), B[:, free],
                               v - B[:, fixed] @ lo[fixed], lo[free], hi[free], "clarabel")
        if sol is None:
            return None
        x[free] = sol
    elif np.abs(B @ x - v).max() > tol:
        return None
    if np.abs(B @ x - v).max() > 1e3 * tol:  # clarabel returned an inaccurate point
        return None
    polished = polish(B, v, lo, hi, x, tol)
    return polished if polished is not None else np.clip(x, lo, hi)


def linear_range(c: FloatArray, B: FloatArray, v: FloatArray, lo: FloatArray,
                 hi: FloatArray) -> tuple[float, float] | None:
    """[min c'T, max c'T] over lo <= T <= hi, B T = v (two LPs); ``None`` if infeasible."""
    from scipy.optimize import linprog

    bounds = list(zip(lo, hi))
    out: list[float] = []
    for sign in (1.0, -1.0):
        res = linprog(sign * c, A_eq=B, b_eq=v, bounds=bounds, method="highs")
        if res.status != 0 or res.fun is None:
            return None
        out.append(sign * float(res.fun))
    return out[0], out[1]


class _FreeMotors:
    """One fault set's problem on the motors that can move (``hi > lo``); the others are
    fixed at ``lo`` and give the fixed thrust ``B lo`` (both entry points read this)."""

    def __init__(self, B: FloatArray, lo: FloatArray, hi: FloatArray, scale: FloatArray) -> None:
        self.n_motors = B.shape[1]
        self.idx = np.flatnonzero(hi - lo > 0)
        self.fixed_thrust = B @ np.where(hi - lo > 0, 0.0, lo)
        self.lo = np.ascontiguousarray(lo[self.idx], dtype=float)
        self.hi = np.ascontiguousarray(hi[self.idx], dtype=float)
        self.B = np.ascontiguousarray(B[:, self.idx], dtype=float)
        self.Bs = self.B / scale[:, None]
        self.scale = scale
        self.u_fixed = np.where(hi - lo > 0, 0.0, lo)
        n = self.idx.size
        self.n = n
        self.H = np.eye(n)
        self.f = np.zeros(n)
        self.all_healthy = n == self.n_motors
        self.has_fixed_thrust = bool(np.any(self.fixed_thrust != 0.0))


class QPSolver:
    """Online constrained allocation for one fault set.

    Parameters
    ----------
    B : (4, n) effectiveness matrix (failed columns zero).
    lo, hi : (n,) thrust bounds (N); motors with ``hi <= lo`` are fixed at ``lo``.
    scale : (4,) wrench units per newton of rotor thrust (thrust 1, roll/pitch L, yaw
        Kt/(Kf S)); the prioritised fallback measures wrench errors in ``v / scale``.
    solver : one of :data:`SOLVERS`.
    prioritised_only : skip the daqp workspace of :meth:`min_energy` (about 0.1 ms to set
        up), for a solver that only serves :meth:`prioritised`; ``min_energy`` then
        raises AllocationError.
    """

    def __init__(self, B: FloatArray, lo: FloatArray, hi: FloatArray, scale: FloatArray,
                 solver: str = DEFAULT_SOLVER, prioritised_only: bool = False) -> None:
        if solver not in SOLVERS:
            raise AllocationError(f"unknown QP solver {solver!r}; choose one of {', '.join(SOLVERS)}")
        self.solver = solver
        self._p = p = _FreeMotors(B, lo, hi, scale)
        n = p.n
        self._prioritised_only = prioritised_only
        if solver == "daqp" and n > 0 and not prioritised_only:
            # daqp: simple bounds first, then the equality rows
            self._sense4 = np.zeros(n + 4, dtype=np.intc)
            self._sense4[n:] = _DAQP_EQ
            self._bu = np.concatenate([p.hi, np.zeros(4)])
            self._bl = np.concatenate([p.lo, np.zeros(4)])
            self._daqp = daqp.Model()  # workspace reused by every call
            self._daqp.setup(p.H, p.f, p.B, self._bu, self._bl, self._sense4)
        if solver == "quadprog":  # C' x >= b with the equalities first
            self._qp_C = np.hstack([p.B.T, np.eye(n), -np.eye(n)])
            self._qp_b = np.concatenate([np.zeros(4), p.lo, -p.hi])
        self._stages = _PrioritisedStages(p)

    @property
    def stage_failures(self) -> int:
        """Stages of :meth:`prioritised` that kept the previous stage's answer."""
        return self._stages.failures

    # ----- minimum energy, exact wrench -------------------------------------------
    def min_energy(self, v: FloatArray) -> FloatArray | None:
        """min 1/2 T'T s.t. B T = v, bounds; the (n,) thrusts, or ``None`` if infeasible."""
        p = self._p
        if p.n == 0:
            return None
        if self._prioritised_only:
            raise AllocationError("this QPSolver was built for the prioritised fallback only")
        w = v - p.fixed_thrust if p.has_fixed_thrust else v
        if not np.isfinite(w).all():  # no exact answer; the prioritised fallback takes it
            return None
        if self.solver == "daqp":
            bu, bl = self._bu, self._bl
            bu[p.n:] = w
            bl[p.n:] = w
            self._daqp.update(bupper=bu, blower=bl)
            x, _, flag, _ = self._daqp.solve()
            if flag <= 0:
                return None
            x = cast(FloatArray, x)  # daqp has no type information
        else:
            x = self._solve_eq(np.asarray(w, dtype=float))
            if x is None or np.abs(p.B @ x - w).max() > 1e-6 * max(1.0, float(np.abs(w).max())):
                return None
        if p.all_healthy:
            return x
        u = p.u_fixed.copy()
        u[p.idx] = x
        return u

    def _solve_eq(self, w: FloatArray) -> FloatArray | None:
        p = self._p
        if self.solver == "quadprog":
            import quadprog

            self._qp_b[:4] = w
            try:
                # quadprog has no type information: its first result is the solution
                return cast(FloatArray, quadprog.solve_qp(p.H, p.f, self._qp_C, self._qp_b, 4)[0])
            except ValueError:  # "constraints are inconsistent, no solution"
                return None
        name = self.solver.split(":", 1)[-1]
        return _qpsolvers_solve(p.H, p.f, p.B, w, p.lo, p.hi, name)

    # ----- prioritised fallback ----------------------------------------------------
    def prioritised(self, v: FloatArray) -> FloatArray:
        """Best-effort thrusts (n,) for any request: thrust > roll/pitch > yaw > energy.

        Stage 1 matches the thrust as closely as the bounds allow (closed form); stage 2
        minimises the roll/pitch error keeping that thrust; stage 3 minimises the yaw
        error keeping both; stage 4 takes the minimum-energy thrusts that keep all
        three. Errors are measured in ``v / scale`` (newtons of rotor thrust). Each
        stage holds the earlier results within a band of 1e-9 of the largest bound, so
        every stage is feasible. Where ``v`` is attainable the result meets it (to the
        band) with minimum energy.
        """
        return self._stages.solve(v)


class _PrioritisedStages:
    """:meth:`QPSolver.prioritised`: the stages' Hessians and bounds, built once per fault set."""

    def __init__(self, p: _FreeMotors) -> None:
        self.p = p
        # prioritised fallback: least-squares stage Hessians (singular: daqp regularises
        # them itself with proximal-point iterations, which keep the optimum exact)
        self.band = 1e-9 * max(1.0, float(np.max(p.hi, initial=1.0)))
        self.thrust_range = (float(p.Bs[0] @ p.lo), float(p.Bs[0] @ p.hi))
        self.H_rp = p.Bs[1:3].T @ p.Bs[1:3]
        self.H_y = np.outer(p.Bs[3], p.Bs[3])
        # largest |row . x| over the bounds, per wrench row (in v / scale)
        span = np.maximum(np.abs(p.lo), np.abs(p.hi))
        self.reach = np.maximum(np.abs(p.Bs) @ span, 1e-9)
        self.failures = 0  # stages that kept the previous stage's answer

    def solve(self, v: FloatArray) -> FloatArray:
        """:meth:`QPSolver.prioritised`."""
        p = self.p
        u = p.u_fixed.copy()
        if p.n == 0:
            return u
        w = self._bounded_request((np.asarray(v, dtype=float) - p.fixed_thrust) / p.scale)
        Bs = p.Bs
        t_lo, t_hi = self.thrust_range
        if w[0] <= t_lo + self.band or w[0] >= t_hi - self.band:
            # the thrust row is positive: the extreme thrusts have one allocation each
            u[p.idx] = p.lo if w[0] <= t_lo + self.band else p.hi
            return u
        t_star = w[0]
        # each stage's answer is clipped into the bounds before the next stage holds what
        # it achieved, so the next stage always has that point inside its band
        # the point of the bounds with exactly that thrust (the thrust row is positive):
        # what a stage keeps if its solver fails, so every stage has a feasible answer
        x = p.lo + (t_star - t_lo) / (t_hi - t_lo) * (p.hi - p.lo)
        x = self._stage(self.H_rp, -Bs[1:3].T @ w[1:3], Bs[:1], np.array([t_star]), True, x)
        x = self._stage(self.H_y, -Bs[3] * w[3], Bs[:3], Bs[:3] @ x, True, x)
        x = self._stage(p.H, p.f, Bs, Bs @ x, False, x)
        u[p.idx] = x
        return u

    def _bounded_request(self, w: FloatArray) -> FloatArray:
        """The request (in ``v / scale``) with NaN taken as 0 and each moment group
        shrunk radially to :data:`REQUEST_BOUND` x the largest moment the bounds can
        give. Far outside the attainable set the best-effort answer depends only on
        the direction of the request; an absurd magnitude (1e18 N m from a body rate
        no gyro reports) made the stages' linear terms so large that daqp failed."""
        if not np.isfinite(w).all():
            w = np.nan_to_num(w, nan=0.0, posinf=1e300, neginf=-1e300)
        reach = self.reach
        for rows in ((1, 2), (3,)):
            sub = w[list(rows)]
            big = float(np.abs(sub).max())
            limit = REQUEST_BOUND * reach[rows[0]]
            if big > limit:
                w = w.copy()
                sub = sub / big  # first to unit size, so the norm cannot overflow
                w[list(rows)] = sub * (limit / max(float(np.linalg.norm(sub)), 1.0))
        return w

    def _stage(self, H: FloatArray, f: FloatArray, A: FloatArray, a: FloatArray,
               singular: bool, x_prev: FloatArray) -> FloatArray:
        """min 1/2 x'Hx + f'x s.t. |A x - a| <= band, bounds (daqp); ``x_prev`` (which
        meets the constraints) if daqp finds no solution even with a widened band."""
        p = self.p
        n = p.n
        bu = np.concatenate([p.hi, a + self.band])
        bl = np.concatenate([p.lo, a - self.band])
        sense = np.zeros(n + A.shape[0], dtype=np.intc)
        for widen in (0.0, 1e3, 1e6):  # the band may be tighter than daqp's tolerance
            bu[n:] = a + self.band * (1.0 + widen)
            bl[n:] = a - self.band * (1.0 + widen)
            if singular:
                x, _, flag, _ = daqp.solve(H, f, A, bu, bl, sense, eps_prox=-1.0)
            else:
                x, _, flag, _ = daqp.solve(H, f, A, bu, bl, sense)
            if flag > 0:
                return np.clip(cast(FloatArray, x), p.lo, p.hi)
        self.failures += 1
        return x_prev
