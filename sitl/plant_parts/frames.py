"""What the plant gives out: :class:`SensorFrame` (noisy readings) and :class:`TrueState` (truth),
both imported from :mod:`sitl.plant`."""

from __future__ import annotations

__all__ = ["SensorFrame", "TrueState", "frame_of"]

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """What the vehicle's sensors report at ``t_s`` (noise included; SI units, NED/FRD)."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    accel_body_m_s2: np.ndarray
    gyro_rad_s: np.ndarray
    rpm: np.ndarray
    current_a: np.ndarray
    voltage_v: float
    pressure_alt_m: float


@dataclass(frozen=True, slots=True)
class TrueState:
    """The true state of the plant (for logs and tests, never for telemetry)."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    euler_rad: np.ndarray
    rates_rad_s: np.ndarray
    quat_wxyz: np.ndarray
    omega_rad_s: np.ndarray
    thrust_n: np.ndarray
    on_ground: bool


def frame_of(t_s: float, r: np.ndarray, voltage_v: float, n_motors: int) -> SensorFrame:
    """The :class:`SensorFrame` at ``t_s`` of readings ``r`` of an airframe of ``n_motors``
    rotors (laid out as in :mod:`sitl.sensors`; its arrays are views of ``r``)."""
    roll, pitch, yaw, p, q, rr = r[0:6].tolist()
    rpm, cur = 15, 15 + n_motors
    return SensorFrame(t_s, roll, pitch, yaw, p, q, rr,
                       r[6:9], r[9:12], r[12:15],   # position, velocity, specific force
                       r[3:6], r[rpm:cur], r[cur:cur + n_motors],  # gyro (the rates' array), rpm, current
                       voltage_v, r.item(cur + n_motors))          # voltage, pressure altitude
