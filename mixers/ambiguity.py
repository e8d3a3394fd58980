"""Which simultaneous double losses the residuals can tell apart (ambiguity classes from B).

When two rotors stop at the same instant the observer sees the sum of what each one's
loss takes from the torque: the pattern of a lost set S, with the known failed set F and
the rotor thrusts T (N) of the moment, is::

    p(S) = (B(F) - B(F | S))[1:4] @ T      (roll, pitch, yaw torque lost, N m)

(B of :func:`mixers.effectiveness.effectiveness_matrix`; the difference also carries the
coaxial partners' change of efficiency on an airframe with interference). The roll, pitch
and yaw residuals follow that torque, and thrust is not among them. For every pair whose
set ``F | S`` the table calls ``controllable`` the pattern either

* ``decides`` it (``"distinct"``): no other candidate pair, no single rotor and no other
  pair of any status gives the same pattern;
* ``coincides`` (``"coinciding"``) with the pattern of another controllable pair (its
  ``twins``): the residuals cannot tell them apart, and choosing the wrong one puts the
  thrust on the dead rotors;
* or ``cancels`` (``"cancelling"``): roll, pitch and yaw of the two losses cancel, only
  thrust is lost and the rotational residuals see nothing.

On both shipped airframes in fault-free hover (equal thrusts) every controllable pair
coincides or cancels: {1,3}~{2,4}, {5,7}~{6,8}, {1,7}~{2,8}, {3,5}~{4,6}, {1,5}~{4,8},
{2,6}~{3,7} coincide and {1,6}, {2,5}, {3,8}, {4,7} cancel (tests/test_mixers_ambiguity.py).
With unequal thrusts (a known failure, a manoeuvre) patterns separate.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from mixers.airframe import Airframe
from mixers.effectiveness import effectiveness_matrix
from mixers.errors import MixersError
from mixers.table import MixerTable

__all__ = ["PairClass", "PairKind", "pair_pattern", "hover_thrusts", "pair_classes", "coinciding_groups"]

PairKind = Literal["distinct", "coinciding", "cancelling"]
Pair = tuple[int, int]


@dataclass(frozen=True)
class PairClass:
    """The ambiguity class of one controllable double loss.

    Attributes
    ----------
    pair : the two lost motors (1-based, sorted).
    kind : ``"distinct"``, ``"coinciding"`` or ``"cancelling"`` (module docstring).
    pattern_nm : (3,) roll, pitch, yaw torque the loss takes (N m).
    twins : other controllable pairs with the same pattern (sorted; empty unless coinciding).
    lookalikes : pairs of other statuses and single rotors with the same pattern (sorted).
    """

    pair: Pair
    kind: PairKind
    pattern_nm: tuple[float, float, float]
    twins: tuple[Pair, ...]
    lookalikes: tuple[tuple[int, ...], ...]


def hover_thrusts(airframe: Airframe, table: MixerTable, failed: Iterable[int] = ()) -> np.ndarray:
    """Rotor thrusts (N, (n,)) of the hover split of the known failed set (the table's)."""
    ratio = table.entry(tuple(sorted(failed))).hover_thrust_ratio
    if ratio is None:
        raise MixersError(f"failed set {sorted(failed)} has no hover solution: give the thrusts explicitly")
    nominal = airframe.hover_thrust_n
    thrust_n: np.ndarray = np.asarray(ratio, dtype=float) * nominal
    return thrust_n


def pair_pattern(airframe: Airframe, lost: Iterable[int], thrust_n: npt.ArrayLike,
                 failed: Iterable[int] = ()) -> np.ndarray:
    """(3,) roll, pitch, yaw torque (N m) that losing ``lost`` takes at thrusts ``thrust_n``."""
    f = frozenset(failed)
    t = np.asarray(thrust_n, dtype=float)
    before = effectiveness_matrix(airframe, f)
    after = effectiveness_matrix(airframe, f | frozenset(lost))
    return np.asarray((before - after)[1:4] @ t, dtype=float)


def _status(table: MixerTable, failed: Iterable[int]) -> str:
    try:
        return table.entry(tuple(sorted(failed))).status
    except MixersError:
        return "uncontrollable"


def pair_classes(airframe: Airframe, table: MixerTable, failed: Iterable[int] = (),
                 thrust_n: npt.ArrayLike | None = None, rel_tol: float = 0.05) -> list[PairClass]:
    """The class of every pair of healthy motors whose loss leaves a ``controllable`` set.

    Parameters
    ----------
    airframe, table
        The vehicle and its offline table (for the statuses and the hover split).
    failed
        Motors already known failed.
    thrust_n
        Rotor thrusts (N) at the moment of the loss; default: the table's hover split of
        ``failed``.
    rel_tol
        Two patterns coincide (or one cancels) within this fraction of one rotor's
        roll/pitch torque at the nominal hover thrust.
    """
    f = tuple(sorted(failed))
    t = hover_thrusts(airframe, table, f) if thrust_n is None else np.asarray(thrust_n, dtype=float)
    nominal = airframe.hover_thrust_n
    tol = rel_tol * nominal * airframe.moment_arm_m
    healthy = [m for m in range(1, airframe.n_motors + 1) if m not in f]
    pairs: list[Pair] = [(a, b) for a, b in itertools.combinations(healthy, 2)]
    patterns = {p: pair_pattern(airframe, p, t, f) for p in pairs}
    singles: dict[tuple[int, ...], np.ndarray] = {(m,): pair_pattern(airframe, (m,), t, f) for m in healthy}
    good = [p for p in pairs if _status(table, f + p) == "controllable"]
    out: list[PairClass] = []
    for p in good:
        pat = patterns[p]
        if float(np.abs(pat).max()) < tol:
            kind: PairKind = "cancelling"
            twins: tuple[Pair, ...] = ()
        else:
            twins = tuple(q for q in good if q != p and float(np.abs(patterns[q] - pat).max()) < tol)
            kind = "coinciding" if twins else "distinct"
        others: dict[tuple[int, ...], np.ndarray] = {**{q: patterns[q] for q in pairs if q not in good}, **singles}
        look = tuple(sorted(q for q, v in others.items() if float(np.abs(v - pat).max()) < tol))
        if kind == "distinct" and look:
            kind = "coinciding"
        out.append(PairClass(p, kind, (float(pat[0]), float(pat[1]), float(pat[2])), twins, look))
    return out


def coinciding_groups(classes: Iterable[PairClass]) -> list[tuple[Pair, ...]]:
    """The groups of controllable pairs that share one pattern (each group sorted, two or more)."""
    seen: set[Pair] = set()
    groups: list[tuple[Pair, ...]] = []
    for c in classes:
        if c.kind != "coinciding" or c.pair in seen or not c.twins:
            continue
        g = tuple(sorted((c.pair, *c.twins)))
        seen.update(g)
        groups.append(g)
    return sorted(groups)
