"""Control effectiveness matrix B of equations (15)-(16).

The allocation variable is each rotor's isolated thrust ``T_i = Kf S omega_i^2`` in
newtons (proportional to the paper's ``u_i = omega_i^2``, so the minimum-energy
solution is the same). Rows of B map the eight rotor thrusts to the wrench
``v = [u_f, tau_phi, tau_theta, tau_psi]`` (N, N m, N m, N m) of equation (4):

    t_i = sigma_i                     (total thrust)
    r_i = d_ri sigma_i L              (roll)
    p_i = d_pi sigma_i L              (pitch)
    y_i = d_yi Kt / (Kf S)            (yaw; drag torque is not reduced by the pair)

with ``sigma_i`` the coaxial efficiency of motor i's pair, which depends on whether
the other rotor of that pair still spins. A failed motor's column is zero.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from mixers.arrays import FloatArray
from mixers.airframe import N_MOTORS, Airframe

__all__ = ["coaxial_efficiency", "effectiveness_matrix", "hover_wrench", "moment_signs"]


def moment_signs(airframe: Airframe) -> FloatArray:
    """Signs d_r, d_p, d_y of equation (6), shape (3, 8), rows roll, pitch, yaw.

    Roll is positive from a rotor on the left (y < 0 in FRD), pitch from a rotor in
    front (x > 0); yaw is the rotor's spin.
    """
    return _static(airframe)[0].copy()


def _static(airframe: Airframe) -> tuple[FloatArray, dict[int, int]]:
    """(moment signs, motor -> its coaxial partner) of an airframe, computed once per
    airframe object (the mixer bank asks for 256 fault sets; hashing a frozen pydantic
    model costs more than the answer, so the cache is by identity)."""
    hit = _STATIC.get(id(airframe))
    if hit is None or hit[0] is not airframe:
        partners = {m.number: n.number for m in airframe.motors for n in airframe.motors
                    if m.pair == n.pair and m.number != n.number}
        signs = _moment_signs(airframe)
        signs.setflags(write=False)
        hit = _STATIC[id(airframe)] = (airframe, signs, partners)
    return hit[1], hit[2]


_STATIC: dict[int, tuple[Airframe, FloatArray, dict[int, int]]] = {}


def _moment_signs(airframe: Airframe) -> FloatArray:
    signs = np.zeros((3, N_MOTORS))
    for m in airframe.motors:
        a = math.radians(m.arm_angle_deg)
        signs[0, m.number - 1] = -np.sign(round(math.sin(a), 12))
        signs[1, m.number - 1] = np.sign(round(math.cos(a), 12))
        signs[2, m.number - 1] = m.spin
    return signs


def coaxial_efficiency(airframe: Airframe, failed: Iterable[int] = ()) -> FloatArray:
    """sigma_i for each motor, shape (8,): the pair's efficiency given which rotors spin.

    A motor in ``failed`` gets 0; a healthy motor whose partner failed gets
    ``efficiency_single``; a healthy motor with a healthy partner ``efficiency_both``.
    """
    failed_set = frozenset(failed)
    partner = _static(airframe)[1]
    sigma = np.zeros(N_MOTORS)
    for k in range(1, N_MOTORS + 1):
        if k in failed_set:
            continue
        both = partner[k] not in failed_set
        sigma[k - 1] = airframe.coaxial.efficiency_both if both else airframe.coaxial.efficiency_single
    return sigma


def effectiveness_matrix(airframe: Airframe, failed: Iterable[int] = ()) -> FloatArray:
    """B of equation (15) for the given failed motors, shape (4, 8), per newton of thrust."""
    failed_set = frozenset(failed)
    sigma = coaxial_efficiency(airframe, failed_set)
    signs = _static(airframe)[0]
    L = airframe.moment_arm_m
    B = np.empty((4, N_MOTORS))
    B[0] = sigma
    B[1] = signs[0] * sigma * L
    B[2] = signs[1] * sigma * L
    B[3] = signs[2] * airframe.torque_per_thrust_m
    for k in failed_set:
        B[:, k - 1] = 0.0
    return B


def hover_wrench(airframe: Airframe) -> FloatArray:
    """v = [m g, 0, 0, 0] of equation (17)."""
    return np.array([airframe.weight_n, 0.0, 0.0, 0.0])
