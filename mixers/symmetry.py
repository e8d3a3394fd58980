"""Symmetries of an airframe: motor relabellings that leave the allocation problem unchanged.

A symmetry is a permutation pi of the motors with a wrench map S (thrust kept, roll and
pitch rotated or reflected, yaw kept or reversed) such that motor j's column of B,
mapped by S, is motor pi(j)'s column, and coaxial partners stay partners. Then the
fault set F and pi(F) have the same status and authority, and their hover thrusts are
permutations of each other. The paper uses this to list only the sets containing
motor 1; the tests use it to check the whole table; :mod:`mixers.paper` uses it to
apply the paper's tables to every fault set.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from itertools import product

import numpy as np

from mixers.arrays import FloatArray
from mixers.airframe import Airframe
from mixers.effectiveness import effectiveness_matrix

__all__ = ["Symmetry", "airframe_symmetries", "canonical_image"]


@dataclass(frozen=True)
class Symmetry:
    """Motor relabelling ``perm`` (motor j -> ``perm[j - 1]``, 1-based) and wrench map S (4x4)."""

    perm: tuple[int, ...]
    S: FloatArray

    def apply(self, failed: Iterable[int]) -> frozenset[int]:
        """The image pi(F) of a fault set."""
        return frozenset(self.perm[m - 1] for m in failed)

    def permute(self, per_motor: FloatArray) -> FloatArray:
        """Move per-motor values: result[pi(j)] = values[j]."""
        out = np.empty_like(per_motor)
        out[np.array(self.perm) - 1] = per_motor
        return out


def _square_maps() -> list[FloatArray]:
    """The 8 signed permutations of (roll, pitch): the symmetries of a square."""
    maps = []
    for swap, s1, s2 in product((False, True), (1, -1), (1, -1)):
        R = np.array([[0, 1], [1, 0]] if swap else [[1, 0], [0, 1]], dtype=float)
        maps.append(np.diag([s1, s2]) @ R)
    return maps


@lru_cache(maxsize=8)
def airframe_symmetries(airframe: Airframe) -> tuple[Symmetry, ...]:
    """Every symmetry of ``airframe`` (the identity first), found from B itself."""
    B = effectiveness_matrix(airframe)
    partner = airframe.partners
    n = airframe.n_motors
    scale = max(1.0, float(np.abs(B).max()))
    found = []
    for R in _square_maps():
        for s_yaw in (1.0, -1.0):
            S = np.eye(4)
            S[1:3, 1:3] = R
            S[3, 3] = s_yaw
            image = S @ B
            perm = []
            for j in range(n):
                match = [k for k in range(n)
                         if np.allclose(B[:, k], image[:, j], atol=1e-12 * scale)]
                if len(match) != 1:
                    break
                perm.append(match[0] + 1)
            if len(perm) != n or len(set(perm)) != n:
                continue
            if any(partner.get(perm[j - 1]) != (None if j not in partner else perm[partner[j] - 1])
                   for j in range(1, n + 1)):
                continue
            S.setflags(write=False)
            found.append(Symmetry(tuple(perm), S))
    found.sort(key=lambda s: s.perm != tuple(range(1, n + 1)))
    return tuple(found)


def canonical_image(airframe: Airframe, failed: Iterable[int],
                    candidates: Iterable[frozenset[int]]) -> tuple[frozenset[int], Symmetry] | None:
    """A symmetry mapping ``failed`` onto one of ``candidates``, and that candidate.

    Returns ``(candidate, symmetry)`` with ``symmetry.apply(failed) == candidate``, or
    ``None`` if no symmetry maps the set onto any candidate.
    """
    fs = frozenset(failed)
    wanted = set(candidates)
    for sym in airframe_symmetries(airframe):
        image = sym.apply(fs)
        if image in wanted:
            return image, sym
    return None
