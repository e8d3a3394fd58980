"""ESC_STATUS (291) and the motor current the SITL reports in it.

The message is defined once in the shared link layer :mod:`ftc_link.dialect`; it is
re-exported here for code written against ``sitl.esc_status``.

:func:`motor_current_a` is the SITL's model of what each ESC measures: the current a
motor draws is the torque it delivers divided by its torque constant
(``PlantConfig.motor_torque_constant_nm_a``, N m/A). That torque is the rotor's
aerodynamic drag ``gain * kt * omega^2`` (``gain`` the fault's effectiveness: 1
healthy, the remaining effectiveness for a partial loss, 0 for a lost propeller) plus
``Jr domega/dt`` while the motor accelerates its rotor. A motor that brakes gets no
current (it does not regenerate into the measurement), a freewheeling or stopped
rotor none either. The plant's sensor kernel (:func:`sitl.sensors.sensor_readings`)
computes the same thing per frame, compiled, with ``PlantConfig.current_noise_a``
of noise on top (a test checks the two agree); the ground station's ESC telemetry and
battery model import this function.

With the default airframe and SITL, a motor draws 5.7 A at full command and 2.3 A at
hover (command 0.4): the current is proportional to the command in steady state
(thrust and drag both go with omega^2).
"""

from __future__ import annotations

import numpy as np

from ftc_link.dialect import ESC_STATUS_CRC_EXTRA, MSG_ID_ESC_STATUS, MAVLinkEscStatus, pack_esc_status

__all__ = ["MSG_ID_ESC_STATUS", "ESC_STATUS_CRC_EXTRA", "MAVLinkEscStatus", "pack_esc_status", "motor_current_a"]


def motor_current_a(omega_rad_s: np.ndarray | float, domega_rad_s2: np.ndarray | float, kt_nm_s2: float,
                    rotor_inertia_kg_m2: float, torque_constant_nm_a: float,
                    gain: np.ndarray | float = 1.0, driven: np.ndarray | bool = True) -> np.ndarray:
    """Modelled motor current (A) of rotors at ``omega_rad_s`` accelerating at ``domega_rad_s2``.

    Parameters
    ----------
    omega_rad_s, domega_rad_s2
        Rotor speeds (rad/s) and their time derivatives (rad/s^2), one per motor (or scalars).
    kt_nm_s2, rotor_inertia_kg_m2
        The rotor's drag coefficient (N m s^2) and inertia (kg m^2) (``airframe.rotor``).
    torque_constant_nm_a
        The motor's torque constant (N m/A).
    gain
        The drag's effectiveness per motor: 1 healthy, the remaining effectiveness of a
        partial loss, 0 for a lost propeller.
    driven
        False for a freewheeling (unpowered) motor: no current.

    Returns
    -------
    numpy.ndarray
        ``max(0, gain kt omega^2 + Jr domega/dt) / torque_constant`` where driven, else 0.
    """
    w = np.asarray(omega_rad_s, dtype=float)
    torque = np.asarray(gain, dtype=float) * kt_nm_s2 * w * w + rotor_inertia_kg_m2 * np.asarray(domega_rad_s2)
    current = np.maximum(torque, 0.0) / torque_constant_nm_a
    return np.where(np.asarray(driven, dtype=bool), current, 0.0)
