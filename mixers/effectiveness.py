"""Control effectiveness matrix B of equations (15)-(16), from the rotor geometry.

The allocation variable is each rotor's isolated thrust ``T_i = Kf S omega_i^2`` in
newtons (proportional to the paper's ``u_i = omega_i^2``, so the minimum-energy
solution is the same). Rows of B map the n rotor thrusts to the wrench
``v = [u_f, tau_phi, tau_theta, tau_psi]`` (N, N m, N m, N m) of equation (4). Column i
is one newton of rotor i's thrust along its axis ``a_i`` at its position ``r_i`` (body
frame FRD, :attr:`mixers.airframe.Airframe.positions_m`):

    t_i = sigma_i (-a_z)                         (total thrust)
    [r_i, p_i, y_i] = sigma_i (r_i x a_i) - spin_i Kt_i / (Kf_i S) a_i
                                                 (roll, pitch, yaw; the drag torque is
                                                  not reduced by the pair)

with ``sigma_i`` the coaxial efficiency of motor i's pair, which depends on whether
the other rotor of that pair still spins. A failed motor's column is zero. For the
paper's octorotor (arms on the diagonals at ``l``, thrust up) this is equation (6):
``t_i = sigma_i``, ``r_i = d_ri sigma_i L``, ``p_i = d_pi sigma_i L``, ``y_i = d_yi Kt/(Kf S)``
with ``L = l sqrt(2)/2``, to the last bit (tests/test_mixers_airframe.py).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from mixers.arrays import FloatArray
from mixers.airframe import Airframe

__all__ = ["coaxial_efficiency", "effectiveness_matrix", "hover_wrench", "moment_signs"]


def moment_signs(airframe: Airframe) -> FloatArray:
    """Signs d_r, d_p, d_y of equation (6), shape (3, n), rows roll, pitch, yaw.

    Roll is positive from a rotor on the left (y < 0 in FRD), pitch from a rotor in
    front (x > 0); yaw is the rotor's spin.
    """
    return _signs(airframe).copy()


def _signs(airframe: Airframe) -> FloatArray:
    """The moment signs of an airframe, computed once per airframe object (the mixer bank
    asks for 256 fault sets; hashing a frozen pydantic model costs more than the answer,
    so the cache is by identity)."""
    hit = _STATIC.get(id(airframe))
    if hit is None or hit[0] is not airframe:
        signs = np.sign(airframe.thrust_columns[1:].copy())
        signs[2] = [m.spin for m in airframe.motors]
        signs.setflags(write=False)
        hit = _STATIC[id(airframe)] = (airframe, signs)
    return hit[1]


_STATIC: dict[int, tuple[Airframe, FloatArray]] = {}


def coaxial_efficiency(airframe: Airframe, failed: Iterable[int] = ()) -> FloatArray:
    """sigma_i for each motor, shape (n,): the pair's efficiency given which rotors spin.

    A motor in ``failed`` gets 0; a healthy motor whose partner failed gets
    ``efficiency_single``; a healthy motor with a healthy partner ``efficiency_both``;
    a rotor without a partner 1.
    """
    failed_set = frozenset(failed)
    partner = airframe.partners
    sigma = np.zeros(airframe.n_motors)
    for k in range(1, airframe.n_motors + 1):
        if k in failed_set:
            continue
        other = partner.get(k)
        if other is None:
            sigma[k - 1] = 1.0
            continue
        both = other not in failed_set
        sigma[k - 1] = airframe.coaxial.efficiency_both if both else airframe.coaxial.efficiency_single
    return sigma


def effectiveness_matrix(airframe: Airframe, failed: Iterable[int] = ()) -> FloatArray:
    """B of equation (15) for the given failed motors, shape (4, n), per newton of thrust."""
    failed_set = frozenset(failed)
    B = airframe.wrench_columns(coaxial_efficiency(airframe, failed_set))
    for k in failed_set:
        B[:, k - 1] = 0.0
    return B


def hover_wrench(airframe: Airframe) -> FloatArray:
    """v = [m g, 0, 0, 0] of equation (17)."""
    return np.array([airframe.weight_n, 0.0, 0.0, 0.0])
