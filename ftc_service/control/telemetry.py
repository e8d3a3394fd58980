"""Typed telemetry values the control core consumes (decoded from MAVLink or the plant).

These are the only inputs of :mod:`ftc_service.control.core`; the MAVLink codec builds them
from messages and the in-process simulator builds them from the plant's sensors.
Times are vehicle time in seconds.

:class:`LatestSamples` holds the latest of each stream given to the core, and what of them
a step has used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AttitudeSample", "EscSample", "LatestSamples", "PositionSample"]


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """Euler angles (rad, ZYX, NED/FRD) and body rates (rad/s): MAVLink ATTITUDE."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float


@dataclass(frozen=True, slots=True)
class PositionSample:
    """Local position and velocity, NED (m, m/s): MAVLink LOCAL_POSITION_NED."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray


@dataclass(frozen=True, slots=True)
class EscSample:
    """Measured rotor speeds (rpm) and motor currents (A) of motors 1..8: MAVLink ESC_STATUS
    (two messages). ``current_a`` is ``None`` where the source reports no current."""

    t_s: float
    rpm: np.ndarray
    current_a: np.ndarray | None = None


class LatestSamples:
    """The latest sample of each stream (None before the first), and what of them a step used already."""

    def __init__(self) -> None:
        self.att: AttitudeSample | None = None
        self.pos: PositionSample | None = None
        self.esc: EscSample | None = None
        self.esc_t_done = -np.inf   # the time of the last ESC sample judged
        self._pos_floats: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
        self._pos_done: PositionSample | None = None   # the position sample given to the detector

    def set_position(self, sample: PositionSample) -> None:
        self.pos = sample
        self._pos_floats = None   # its vectors as float tuples, made at the next step

    def position_floats(self) -> tuple[tuple[float, float, float] | None, tuple[float, float, float] | None]:
        """The latest position sample's position and velocity (NED) as float tuples, once per
        sample (the controller reads them element by element, several times a period)."""
        pos = self.pos
        if pos is None:
            return None, None
        if self._pos_floats is None:
            p, v = pos.pos_ned_m, pos.vel_ned_m_s
            self._pos_floats = ((float(p[0]), float(p[1]), float(p[2])), (float(v[0]), float(v[1]), float(v[2])))
        return self._pos_floats

    def fresh_vel_down(self) -> float | None:
        """The vertical speed (m/s, down) of a position sample new this period, once."""
        pos = self.pos
        if pos is None or pos is self._pos_done:
            return None
        self._pos_done = pos
        return float(pos.vel_ned_m_s[2])

    def unjudged_esc(self) -> EscSample | None:
        """The latest ESC sample if it is newer than the last one judged, else None."""
        esc = self.esc
        return esc if esc is not None and esc.t_s > self.esc_t_done else None
