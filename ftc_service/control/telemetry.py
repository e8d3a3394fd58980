"""Typed telemetry values the control core consumes (decoded from MAVLink or the plant).

These are the only inputs of :mod:`ftc_service.control.core`; the MAVLink codec builds them
from messages and the in-process simulator builds them from the plant's sensors.
Times are vehicle time in seconds.

They are named tuples: immutable like a frozen dataclass, built in a third of its time
(one of each a control period, in the daemon and in ``ftc simulate``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["AttitudeSample", "EscSample", "PositionSample"]


class AttitudeSample(NamedTuple):
    """Euler angles (rad, ZYX, NED/FRD) and body rates (rad/s): MAVLink ATTITUDE."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float


class PositionSample(NamedTuple):
    """Local position and velocity, NED (m, m/s): MAVLink LOCAL_POSITION_NED."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray


class EscSample(NamedTuple):
    """Measured rotor speeds (rpm) and motor currents (A) of motors 1..8: MAVLink ESC_STATUS
    (two messages). ``current_a`` is ``None`` where the source reports no current."""

    t_s: float
    rpm: np.ndarray
    current_a: np.ndarray | None = None
