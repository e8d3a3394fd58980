"""The paper's own allocation: equation (19), equation (20) and Tables II-IV as data.

Entries are the reallocated rotor thrusts as multiples of the nominal hover thrust F
(``F_i' = r_i F_i``), motor 1..8. ``None`` marks the cases the paper reports as having
no solution ("-" in Table III). The paper lists only the sets containing motor 1 (and
seven four-failure sets); :func:`paper_ratios` extends it to every set by the
airframe's symmetries (:mod:`mixers.symmetry`). Table III does not list 1&4&8 and
1&5&8; Table IV does not list 1&3&6&8 (the mirror image of its own 2&4&5&7).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from mixers.arrays import FloatArray
from mixers.airframe import Airframe
from mixers.errors import AllocationError
from mixers.faultset import validate_fault_set
from mixers.symmetry import canonical_image

__all__ = [
    "is_paper_layout", "nominal_mixing", "paper_law", "paper_ratios", "EQUATION_20", "PAPER_ENTRIES", "TABLE_II",
    "TABLE_III", "TABLE_IV",
]


def _r(**ratios: float) -> tuple[float, ...]:
    """Ratios by motor, e.g. _r(m2=2, m4=2, m5=1, ...); unnamed motors get 0."""
    return tuple(float(ratios.get(f"m{k}", 0.0)) for k in range(1, 9))


def _fs(*motors: int) -> frozenset[int]:
    return frozenset(motors)


_ONE_THIRD = 4.0 / 3.0

#: Equation (20): motor 1 failed.
EQUATION_20 = {_fs(1): _r(m2=1.5, m3=1, m4=1.5, m5=1, m6=0.5, m7=1, m8=1.5)}

#: Table II: two failures, motor 1 and i.
TABLE_II = {
    _fs(1, 2): _r(m3=2, m4=2, m7=2, m8=2),
    _fs(1, 3): _r(m2=2, m4=2, m5=1, m6=1, m7=1, m8=1),
    _fs(1, 4): _r(m2=2, m3=2, m5=2, m8=2),
    _fs(1, 5): _r(m2=1, m3=1, m4=2, m6=1, m7=1, m8=2),
    _fs(1, 6): _r(m2=_ONE_THIRD, m3=_ONE_THIRD, m4=_ONE_THIRD, m5=_ONE_THIRD, m7=_ONE_THIRD,
                  m8=_ONE_THIRD),
    _fs(1, 7): _r(m2=2, m3=1, m4=1, m5=1, m6=1, m8=2),
    _fs(1, 8): _r(m2=2, m4=2, m5=2, m7=2),
}

#: Table III: three failures containing motor 1; None where the paper found no solution.
TABLE_III: dict[frozenset[int], tuple[float, ...] | None] = {
    _fs(1, 2, 3): None, _fs(1, 2, 4): None, _fs(1, 2, 7): None, _fs(1, 2, 8): None,
    _fs(1, 2, 5): _r(m3=2, m4=2, m7=2, m8=2),
    _fs(1, 2, 6): _r(m3=2, m4=2, m7=2, m8=2),
    _fs(1, 3, 4): None,
    _fs(1, 3, 5): _r(m2=1.5, m4=2.5, m6=1.5, m7=1, m8=1.5),
    _fs(1, 3, 6): _r(m2=2, m4=2, m5=2, m7=2),
    _fs(1, 3, 8): _r(m2=2, m4=2, m5=2, m7=2),
    _fs(1, 3, 7): _r(m2=2.5, m4=1.5, m5=1, m6=1.5, m8=1.5),
    _fs(1, 4, 5): None,
    _fs(1, 4, 6): _r(m2=2, m3=2, m5=2, m8=2),
    _fs(1, 4, 7): _r(m2=2, m3=2, m5=2, m8=2),
    _fs(1, 5, 6): _r(m3=2, m4=2, m7=2, m8=2),
    _fs(1, 5, 7): _r(m2=1.5, m3=1, m4=1.5, m6=1.5, m8=2.5),
    _fs(1, 6, 7): _r(m2=2, m3=2, m5=2, m8=2),
    _fs(1, 6, 8): _r(m2=2, m4=2, m5=2, m7=2),
    _fs(1, 7, 8): None,
}

#: Table IV: the four-failure sets for which the paper found a solution.
TABLE_IV = {
    _fs(1, 2, 5, 6): _r(m3=2, m4=2, m7=2, m8=2),
    _fs(1, 3, 5, 7): _r(m2=2, m4=2, m6=2, m8=2),
    _fs(1, 4, 6, 7): _r(m2=2, m3=2, m5=2, m8=2),
    _fs(2, 3, 5, 8): _r(m1=2, m4=2, m6=2, m7=2),
    _fs(2, 4, 5, 7): _r(m1=2, m3=2, m6=2, m8=2),
    _fs(2, 4, 6, 8): _r(m1=2, m3=2, m5=2, m7=2),
    _fs(3, 4, 7, 8): _r(m1=2, m2=2, m5=2, m6=2),
}

#: Every set the paper gives an entry for (a ratio tuple, or None for "-").
PAPER_ENTRIES: dict[frozenset[int], tuple[float, ...] | None] = {
    frozenset(): (1.0,) * 8, **EQUATION_20, **TABLE_II, **TABLE_III, **TABLE_IV,
}

_SOURCE = {**{k: "equation (20)" for k in EQUATION_20}, **{k: "Table II" for k in TABLE_II},
           **{k: "Table III" for k in TABLE_III}, **{k: "Table IV" for k in TABLE_IV},
           frozenset(): "equation (19)"}


#: Equation (6): signs of roll, pitch and yaw of motors 1..8 (the paper's numbering).
_EQUATION_6_SIGNS = ((-1, -1, -1, -1, 1, 1, 1, 1), (-1, -1, 1, 1, 1, 1, -1, -1),
                     (-1, 1, 1, -1, -1, 1, 1, -1))
_EQUATION_6_PARTNERS = {1: 2, 2: 1, 3: 4, 4: 3, 5: 6, 6: 5, 7: 8, 8: 7}


def is_paper_layout(airframe: Airframe) -> bool:
    """Whether the airframe is the paper's octorotor numbered as in equation (6) (its
    tables apply): eight rotors, the signs of (6) and the pairs (1,2), (3,4), (5,6), (7,8)."""
    from mixers.effectiveness import moment_signs

    return (airframe.n_motors == 8 and airframe.partners == _EQUATION_6_PARTNERS
            and moment_signs(airframe).tolist() == [list(map(float, r)) for r in _EQUATION_6_SIGNS])


def paper_ratios(airframe: Airframe, failed: Iterable[int]) -> tuple[FloatArray | None, str | None]:
    """The paper's hover ratios for a fault set, directly or by symmetry.

    Returns
    -------
    (ratios, how): ``ratios`` (8,) multiples of F, or ``None`` where the paper says
    "no solution"; ``how`` names the source, e.g. ``"Table II"`` or
    ``"Table II (1&5, by symmetry)"``; ``(None, None)`` when the paper has no entry, or
    the airframe is not the paper's layout (:func:`is_paper_layout`).
    """
    fs = validate_fault_set(failed, airframe.n_motors)
    if not is_paper_layout(airframe):
        return None, None
    if fs in PAPER_ENTRIES:
        r = PAPER_ENTRIES[fs]
        return (None if r is None else np.array(r)), _SOURCE[fs]
    hit = canonical_image(airframe, fs, PAPER_ENTRIES.keys())
    if hit is None:
        return None, None
    image, sym = hit
    r = PAPER_ENTRIES[image]
    how = f"{_SOURCE[image]} ({'&'.join(map(str, sorted(image)))}, by symmetry)"
    if r is None:
        return None, how
    # motor j of this set plays the part of motor perm[j] of the paper's set
    return np.array([r[sym.perm[j] - 1] for j in range(8)]), how


def nominal_mixing(airframe: Airframe) -> FloatArray:
    """Equation (19) as a matrix (8x4): T_i = (1/8)(u_f/s +- tau_phi/(s L) +- tau_theta/(s L) +- tau_psi Kf S/Kt).

    With s = sigma (the coaxial efficiency of a full pair) this is the pseudo-inverse
    of the fault-free B; the thrusts T_i = Kf S omega_i^2 give the paper's speeds.
    """
    from mixers.effectiveness import effectiveness_matrix

    return np.linalg.pinv(effectiveness_matrix(airframe)).astype(np.float64, copy=False)


def paper_law(airframe: Airframe, failed: Iterable[int]) -> FloatArray:
    """The paper's mixer for a fault set: diag(ratios) @ equation (19), shape (8, 4).

    Raises
    ------
    AllocationError if the paper has no solution or no entry for the set.
    """
    ratios, how = paper_ratios(airframe, failed)
    if ratios is None:
        reason = "gives no solution" if how else "has no entry"
        raise AllocationError(
            f"the paper {reason} for failed motors {sorted(failed)}"
            + (f" ({how})" if how else "") + "; use the 'table' or 'qp' allocator"
        )
    return ratios[:, None] * nominal_mixing(airframe)
