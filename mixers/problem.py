"""The allocation problem of one fault set: effectiveness, thrust bounds, units.

Bundles what every solver and analysis needs for a set of failed motors, so that the
table builder, the controllability analysis and the runtime allocators agree on the
bounds (a healthy rotor ``min_thrust_n..max_thrust_n``, a failed one ``0..0``) and on
the wrench units used to compare errors across axes.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from mixers.arrays import BoolArray, FloatArray
from mixers.airframe import Airframe
from mixers.effectiveness import effectiveness_matrix, hover_wrench
from mixers.faultset import validate_fault_set

__all__ = ["AllocationProblem", "wrench_scale"]


def wrench_scale(airframe: Airframe) -> FloatArray:
    """Wrench units per newton of rotor thrust: [1, L, L, Kt/(Kf S)], shape (4,).

    Dividing a wrench by this expresses every axis in newtons of (isolated) rotor
    thrust, so that distances in wrench space (the ACAI, the errors of the prioritised
    fallback) weigh the axes alike.
    """
    L = airframe.moment_arm_m
    return np.array([1.0, L, L, airframe.torque_per_thrust_m])


@dataclass(frozen=True)
class AllocationProblem:
    """B, bounds and units for one fault set.

    Attributes
    ----------
    failed : sorted failed motors (1-based).
    B : (4, n) effectiveness matrix, N and N m per newton of rotor thrust.
    lo, hi : (n,) rotor thrust bounds (N); 0, 0 for a failed motor.
    scale : (4,) see :func:`wrench_scale`.
    hover : (4,) the hover wrench [m g, 0, 0, 0].
    """

    failed: tuple[int, ...]
    B: FloatArray
    lo: FloatArray
    hi: FloatArray
    scale: FloatArray
    hover: FloatArray

    @classmethod
    def of(cls, airframe: Airframe, failed: Iterable[int] = ()) -> "AllocationProblem":
        fs = validate_fault_set(failed, airframe.n_motors)
        healthy = np.array([k not in fs for k in range(1, airframe.n_motors + 1)])
        lo = np.where(healthy, airframe.min_thrust_n, 0.0)
        hi = np.where(healthy, airframe.max_thrust_n, 0.0)
        return cls(tuple(sorted(fs)), effectiveness_matrix(airframe, fs), lo, hi,
                   wrench_scale(airframe), hover_wrench(airframe))

    @property
    def healthy(self) -> BoolArray:
        """Boolean mask (n,) of the motors that can still produce thrust."""
        return self.hi > self.lo
