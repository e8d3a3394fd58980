"""Partner relief: a failed rotor's live coaxial partner carries less, by the null space of B.

The minimum-energy mixer of a set with one rotor of an arm failed leans on that arm's
other rotor: on the coaxial octorotors it turns at about 1.65 times its hover thrust,
balanced by the diagonally opposite arm. That partner is the arm's most likely next
fault, and when it goes the torque it leaves is its thrust times the arm: a vehicle that
then loses the whole arm tips towards it at a rate no remaining rotor can take back
(the rotors in line with the lost arm's axis give no torque about it, the opposite arm
only pushes further), until the spinning descent has built up its spin. That rate is
the partner's thrust times the time to isolate it: with the minimum-energy mixer the
spin-up tolerates 0.02-0.03 s without rpm, less than an observer can give.

:class:`PartnerRelief` moves the commands along the null space of the set's B (the same
thrust, roll, pitch and yaw moments, exactly) so that each live partner of a failed rotor
turns at most ``fraction`` of the nominal hover thrust, as far as the rotors' bounds
allow. Per set, prebuilt at start: ``D = N pinv(N_P)`` (``N`` a basis of the null space
over the working rotors, ``N_P`` its rows of the partners), so that ``c - D e`` lowers
the partners by ``e`` and changes no moment; in the period one matrix-vector product and
a bound check.

Pure: no clock, no I/O.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from mixers.airframe import Airframe
from mixers.effectiveness import effectiveness_matrix

__all__ = ["PartnerRelief", "relief_directions"]


def relief_directions(airframe: Airframe, failed: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray] | None:
    """``(partner indices (0-based), D (n, k))`` of module docstring for ``failed``, or
    ``None`` where no failed rotor has a live partner or B leaves no room (no null space)."""
    fs = frozenset(failed)
    partners = airframe.partners
    live = sorted({partners[m] - 1 for m in fs if m in partners and partners[m] not in fs})
    if not live:
        return None
    n = airframe.n_motors
    working = [i for i in range(n) if i + 1 not in fs]
    b = effectiveness_matrix(airframe, failed)[:, working]
    _, sv, vt = np.linalg.svd(b)
    rank = int((sv > 1e-9 * max(1.0, float(sv.max(initial=0.0)))).sum())
    null = vt[rank:].T                                   # (len(working), dim)
    if null.shape[1] == 0:
        return None
    rows = [working.index(i) for i in live]
    d = np.zeros((n, len(live)))
    d[working] = null @ np.linalg.pinv(null[rows])
    return np.array(live, dtype=int), d


class PartnerRelief:
    """The relief of module docstring for every set in ``sets`` (prebuilt), at ``fraction``
    of the nominal hover thrust (``airframe.weight_n / n``, isolated thrust) per partner."""

    def __init__(self, airframe: Airframe, sets: Iterable[tuple[int, ...]], fraction: float) -> None:
        self.fraction = float(fraction)
        self.target = (self.fraction * airframe.weight_n / (airframe.n_motors * airframe.coaxial.efficiency_both)
                       / airframe.max_thrust_n)        # normalised command
        # per set: the partners (0-based) and D's columns as lists (eight numbers: plain
        # floats are cheaper than numpy's calls in the period)
        self._by_set: dict[tuple[int, ...], tuple[list[int], list[list[float]]]] = {}
        for failed in sets:
            found = relief_directions(airframe, tuple(sorted(failed)))
            if found is not None:
                idx, d = found
                self._by_set[tuple(sorted(failed))] = (idx.tolist(), d.T.tolist())

    def covers(self, failed: tuple[int, ...]) -> bool:
        """Does ``failed`` have a live partner to relieve?"""
        return tuple(sorted(failed)) in self._by_set

    def apply(self, failed: tuple[int, ...], controls: np.ndarray) -> np.ndarray:
        """``controls`` (normalised, in [0, 1]) with the partners of ``failed`` lowered towards
        the target along the null space, as far as every command stays in [0, 1]."""
        found = self._by_set.get(failed)
        if found is None:
            return controls
        idx, cols = found
        c = controls.tolist()
        target = self.target
        delta: list[float] | None = None
        for i, col in zip(idx, cols):
            e = c[i] - target
            if e > 0.0:
                delta = [x * e for x in col] if delta is None else [y + x * e for y, x in zip(delta, col)]
        if delta is None:
            return controls
        scale = 1.0
        for cj, dl in zip(c, delta):
            if dl > 1e-12:
                q = cj / dl
            elif dl < -1e-12:
                q = (cj - 1.0) / dl
            else:
                continue
            if q < scale:
                scale = q
        if scale <= 0.0:
            return controls
        # clipped: a bound reached, to the last bit
        out = [cj - scale * dl for cj, dl in zip(c, delta)]
        return np.array([0.0 if v < 0.0 else 1.0 if v > 1.0 else v for v in out])
