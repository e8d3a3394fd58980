"""Guidance: smooth position, velocity and acceleration references for the position loop.

Pure functions and small value classes (no clock, no I/O); the flight controller
(:mod:`ftc_service.control.controller`) samples them once per control period.

Frame: the *plan frame* has its origin at the take-off point; a point is
``(north_m, east_m, alt_m)`` with the altitude positive up, above the take-off point.
Velocities and accelerations are given in the same axes (north, east, up).

* :func:`trapezoid` is the motion along a straight line of length ``L``: accelerate at
  ``a`` to the cruise speed ``v``, cruise, decelerate at ``a`` to a stop at ``L``
  (a triangle if the line is too short to reach ``v``). Speed is continuous, the
  acceleration steps between ``+a``, ``0`` and ``-a``: the position loop gets the
  acceleration as a feed-forward term, so it does not lag the reference at speed.
* :class:`StraightLeg` is one leg from a start point to a target point sampled at a
  time since its start; it holds the target after its duration.
* :func:`slew` moves a velocity vector towards a setpoint at a bounded acceleration
  (velocity commands and the stop before a hold).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = ["GuidanceMode", "Reference", "StraightLeg", "Vec3", "leg_speed", "slew", "trapezoid", "trapezoid_duration"]

Vec3 = tuple[float, float, float]


class GuidanceMode(str, enum.Enum):
    """What the controller's reference is doing (``FlightController.guidance``)."""

    IDLE = "idle"            #: on the ground, motors off, waiting for a take-off
    TAKEOFF = "takeoff"      #: vertical climb to the commanded altitude over the take-off position
    HOLD = "hold"            #: stop (bounded deceleration), then hold the stop point
    GOTO = "goto"            #: a straight leg to a point, then hold there
    VELOCITY = "velocity"    #: follow a velocity setpoint (the position reference integrates it)
    LAND = "land"            #: stop horizontally, descend at the landing rate, motors off on the ground


@dataclass(frozen=True, slots=True)
class Reference:
    """A sample of the reference in the plan frame (north, east, up), SI units."""

    pos_m: Vec3
    vel_m_s: Vec3
    acc_m_s2: Vec3


def trapezoid(distance_m: float, speed_m_s: float, accel_m_s2: float, t_s: float) -> tuple[float, float, float]:
    """Distance covered, speed and acceleration at ``t_s`` along a rest-to-rest straight line.

    Parameters
    ----------
    distance_m
        Length of the line (m, >= 0).
    speed_m_s
        Cruise speed (m/s, > 0).
    accel_m_s2
        Acceleration and deceleration (m/s^2, > 0).
    t_s
        Time since the start (s); before 0 the profile is at rest at 0, after its
        duration at rest at ``distance_m``.

    Returns
    -------
    (s_m, v_m_s, a_m_s2)
    """
    if distance_m <= 0.0 or t_s <= 0.0:
        return (max(0.0, distance_m) if t_s > 0.0 else 0.0, 0.0, 0.0)
    v = min(speed_m_s, math.sqrt(distance_m * accel_m_s2))   # triangle if the cruise speed is never reached
    t_acc = v / accel_m_s2
    d_acc = 0.5 * v * t_acc
    t_cruise = (distance_m - 2.0 * d_acc) / v
    t_end = 2.0 * t_acc + t_cruise
    if t_s >= t_end:
        return (distance_m, 0.0, 0.0)
    if t_s < t_acc:
        return (0.5 * accel_m_s2 * t_s * t_s, accel_m_s2 * t_s, accel_m_s2)
    if t_s < t_acc + t_cruise:
        return (d_acc + v * (t_s - t_acc), v, 0.0)
    tr = t_end - t_s
    return (distance_m - 0.5 * accel_m_s2 * tr * tr, accel_m_s2 * tr, -accel_m_s2)


def trapezoid_duration(distance_m: float, speed_m_s: float, accel_m_s2: float) -> float:
    """Duration (s) of :func:`trapezoid`'s profile."""
    if distance_m <= 0.0:
        return 0.0
    v = min(speed_m_s, math.sqrt(distance_m * accel_m_s2))
    return v / accel_m_s2 + distance_m / v


def leg_speed(start: Vec3, end: Vec3, speed_m_s: float, climb_m_s: float, descent_m_s: float) -> float:
    """Speed along the line from ``start`` to ``end``: ``speed_m_s``, less where the vertical part is too fast.

    The vertical component of the speed stays within ``climb_m_s`` going up and
    ``descent_m_s`` going down.
    """
    dn, de, du = (end[0] - start[0], end[1] - start[1], end[2] - start[2])
    length = math.sqrt(dn * dn + de * de + du * du)
    if length <= 0.0 or du == 0.0:
        return speed_m_s
    vmax = climb_m_s if du > 0 else descent_m_s
    return min(speed_m_s, vmax * length / abs(du))


@dataclass(frozen=True, slots=True)
class StraightLeg:
    """A rest-to-rest straight leg from ``start`` to ``end`` (plan frame), then a hold at ``end``.

    ``speed_m_s`` is the cruise speed along the line, ``accel_m_s2`` the acceleration
    of :func:`trapezoid`.
    """

    start: Vec3
    end: Vec3
    speed_m_s: float
    accel_m_s2: float

    @property
    def length_m(self) -> float:
        return math.dist(self.start, self.end)

    @property
    def duration_s(self) -> float:
        return trapezoid_duration(self.length_m, self.speed_m_s, self.accel_m_s2)

    def sample(self, t_s: float) -> Reference:
        """The reference ``t_s`` seconds after the leg's start."""
        length = self.length_m
        if length <= 0.0:
            return Reference(self.end, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        s, v, a = trapezoid(length, self.speed_m_s, self.accel_m_s2, t_s)
        u = tuple((e - b) / length for b, e in zip(self.start, self.end))
        pos = tuple(b + s * ui for b, ui in zip(self.start, u))
        return Reference(pos, (v * u[0], v * u[1], v * u[2]), (a * u[0], a * u[1], a * u[2]))  # type: ignore[arg-type]


def slew(vel_m_s: Vec3, target_m_s: Vec3, accel_m_s2: float, dt_s: float) -> tuple[Vec3, Vec3]:
    """Move ``vel_m_s`` towards ``target_m_s`` by at most ``accel_m_s2 * dt_s``.

    Returns the new velocity and the acceleration used (the feed-forward term).
    """
    d = (target_m_s[0] - vel_m_s[0], target_m_s[1] - vel_m_s[1], target_m_s[2] - vel_m_s[2])
    n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    step = accel_m_s2 * dt_s
    if n <= step or dt_s <= 0.0:
        if dt_s <= 0.0:
            return vel_m_s, (0.0, 0.0, 0.0)
        return target_m_s, (d[0] / dt_s, d[1] / dt_s, d[2] / dt_s)
    k = step / n
    acc = (accel_m_s2 * d[0] / n, accel_m_s2 * d[1] / n, accel_m_s2 * d[2] / n)
    return (vel_m_s[0] + k * d[0], vel_m_s[1] + k * d[1], vel_m_s[2] + k * d[2]), acc
