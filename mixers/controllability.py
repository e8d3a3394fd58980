"""Controllability around hover: the available control authority index (ACAI).

The attainable set of a fault set is the zonotope ``Omega = {B T : lo <= T <= hi}``.
Following Du, Quan, Yang and Cai ("Controllability analysis for multirotor helicopter
rotor degradation and failure", JGCD 2015), the ACAI of a wrench G is its signed
distance to the boundary of Omega: the radius of the largest ball around G inside
Omega, or minus the distance from G to Omega when G is outside. G is in the interior
(full authority in every direction) exactly when the ACAI is positive.

:func:`acai` computes it from the facets of the zonotope: every m-1 linearly
independent generators span a facet direction with normal xi, and the facet lies at
``|xi . (c - G)|`` ... ``sum_j |xi . b_j| (hi_j - lo_j) / 2`` from the centre c.
:func:`axis_reach` is an independent check by linear programming: how far G can move
along each coordinate axis inside Omega.

Distances are meant to be taken in scaled wrench units (``v / wrench_scale``, newtons
of rotor thrust on every axis); the functions themselves accept any units.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from mixers.arrays import FloatArray

__all__ = ["acai", "axis_reach", "cross_polytope_inradius", "distance_to_attainable"]


def distance_to_attainable(B: FloatArray, lo: FloatArray, hi: FloatArray,
                           point: FloatArray) -> float:
    """Euclidean distance from ``point`` to ``{B T : lo <= T <= hi}`` (bounded least squares)."""
    from scipy.optimize import lsq_linear

    free = hi > lo
    target = point - B[:, ~free] @ lo[~free]
    if not free.any():
        return float(np.linalg.norm(target))
    res = lsq_linear(B[:, free], target, bounds=(lo[free], hi[free]), method="bvls",
                     tol=1e-14)
    return float(np.linalg.norm(B[:, free] @ res.x - target))


def acai(B: FloatArray, lo: FloatArray, hi: FloatArray, point: FloatArray,
         rank_tol: float = 1e-9) -> float:
    """Available control authority index of ``point`` for ``{B T : lo <= T <= hi}``.

    Parameters
    ----------
    B : (m, n) generators (columns), in the units distances are measured in.
    lo, hi : (n,) bounds; columns with ``hi <= lo`` or zero are fixed at ``lo``.
    point : (m,) the wrench whose authority is measured (usually the hover wrench).
    rank_tol : relative singular-value threshold for linear independence.

    Returns
    -------
    Signed distance from ``point`` to the boundary: > 0 inside, 0 on the boundary
    (or when the attainable set is flat, rank B < m, and contains the point), < 0
    outside (minus the distance to the set).
    """
    B = np.asarray(B, dtype=float)
    m = B.shape[0]
    width = hi - lo
    norms = np.linalg.norm(B, axis=0)
    gen = (width > 0) & (norms > rank_tol * max(1.0, float(norms.max(initial=0.0))))
    centre = B @ np.where(gen, (lo + hi) / 2.0, lo)
    G = B[:, gen] / np.linalg.norm(B[:, gen], axis=0)  # unit generators for the normals
    Bg, wg = B[:, gen], width[gen]
    k = Bg.shape[1]
    if k < m or np.linalg.matrix_rank(Bg, tol=rank_tol * max(1.0, np.abs(Bg).max())) < m:
        dist = distance_to_attainable(B, lo, hi, point)
        return 0.0 if dist <= 1e-9 * max(1.0, float(np.abs(point).max())) else -dist
    combos = np.array(list(combinations(range(k), m - 1)), dtype=int)
    mats = np.transpose(G[:, combos], (1, 2, 0))  # (n_combos, m-1, m)
    _, s, vh = np.linalg.svd(mats)
    independent = s[:, -1] > rank_tol
    xi = vh[independent, -1, :]  # unit normals, (n_facets, m)
    half_width = 0.5 * np.abs(xi @ Bg) @ wg
    offset = np.abs(xi @ (centre - point))
    d = float(np.min(half_width - offset))
    if d < 0:
        return -distance_to_attainable(B, lo, hi, point)
    return d


def axis_reach(B: FloatArray, lo: FloatArray, hi: FloatArray, point: FloatArray) -> FloatArray:
    """How far ``point`` can move along each axis inside the attainable set (LPs).

    For each axis i and sign s, solves max t s.t. B T = point + s t e_i, lo <= T <= hi.

    Returns
    -------
    (m, 2) array: column 0 the reach along +e_i, column 1 along -e_i; ``-inf`` where
    the line through ``point`` misses the set. The point is interior exactly when all
    entries are positive, and then the ACAI lies between
    :func:`cross_polytope_inradius` of this array and its minimum.
    """
    from scipy.optimize import linprog

    m, n = B.shape
    reach = np.full((m, 2), -np.inf)
    bounds = [(a, b) for a, b in zip(lo, hi)] + [(None, None)]
    c = np.zeros(n + 1)
    c[-1] = -1.0
    for i in range(m):
        for j, s in enumerate((1.0, -1.0)):
            A = np.hstack([B, -s * np.eye(m)[:, [i]]])
            res = linprog(c, A_eq=A, b_eq=point, bounds=bounds, method="highs")
            if res.status == 0 and res.fun is not None:
                reach[i, j] = -res.fun
    return reach


def cross_polytope_inradius(reach: FloatArray) -> float:
    """Inradius of the convex hull of ``point +- reach e_i`` (a lower bound on the ACAI).

    The hull's facet in each orthant passes through the m points at ``r_i e_i``; its
    distance from the centre is ``1 / sqrt(sum 1 / r_i^2)``; the worst orthant takes the
    smaller reach of each axis. Zero if any reach is not positive.
    """
    r = np.min(reach, axis=1)
    if np.any(r <= 0):
        return 0.0
    return float(1.0 / np.sqrt(np.sum(1.0 / r**2)))
