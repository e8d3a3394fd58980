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


#: SensorFrame's slot setters in field order (what its frozen __init__ does through object.__setattr__,
#: at half the cost: a frame is built every control period)
_FRAME_SLOTS = tuple(SensorFrame.__dict__[name].__set__ for name in SensorFrame.__dataclass_fields__)


def frame_of(t_s: float, r: np.ndarray, voltage_v: float) -> SensorFrame:
    """The :class:`SensorFrame` at ``t_s`` of readings ``r`` (its arrays are views of ``r``).

    The same object as ``SensorFrame(t_s, roll, ..., pressure_alt_m)``, built slot by slot.
    """
    roll, pitch, yaw, p, q, rr = r[0:6].tolist()
    f = object.__new__(SensorFrame)
    s = _FRAME_SLOTS
    s[0](f, t_s)
    s[1](f, roll)
    s[2](f, pitch)
    s[3](f, yaw)
    s[4](f, p)
    s[5](f, q)
    s[6](f, rr)
    s[7](f, r[6:9])           # position
    s[8](f, r[9:12])          # velocity
    s[9](f, r[12:15])         # specific force
    s[10](f, r[3:6])          # gyro (the rates' array)
    s[11](f, r[15:23])        # rpm
    s[12](f, r[23:31])        # current
    s[13](f, voltage_v)
    s[14](f, r.item(31))      # pressure altitude
    return f
