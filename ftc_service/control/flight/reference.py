"""What the position loop tracks and the guidance command that shapes it.

:class:`TrackedReference` is the reference (plan frame: north and east of the take-off
point, altitude above it): position, velocity and acceleration, the last fed forward.
:class:`GuidanceCommands` is the command in force (:mod:`ftc_service.control.guidance`):
a take-off request and its altitude, a straight leg (pending until the reference has
stopped), a velocity setpoint; it advances the reference once per period while hovering
and says whether the command is done.
"""

from __future__ import annotations

import math

from ftc_service.errors import GuidanceError
from ftc_service.control.flight.settings import MAX_ALTITUDE_M, MAX_RANGE_M, ControllerConfig
from ftc_service.control.guidance import GuidanceMode, Reference, StraightLeg, Vec3, leg_speed, slew

__all__ = ["GuidanceCommands", "TrackedReference", "check_goto", "check_number", "check_velocity"]


def check_number(name: str, value: float, low: float, high: float, low_open: bool = False) -> None:
    """A command's argument: a finite number within ``[low, high]`` (``low`` excluded if ``low_open``), else GuidanceError."""
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise GuidanceError(f"{name} must be a finite number, not {value!r}")
    if value > high or value < low or (low_open and value == low):
        raise GuidanceError(f"{name} = {value} is out of range ({low}{', exclusive' if low_open else ''} "
                            f"to {high})")


def check_goto(config: ControllerConfig, north_m: float, east_m: float, alt_m: float, speed_m_s: float) -> None:
    """The arguments of a ``goto``: within range, below ``MAX_ALTITUDE_M``, at most ``max_speed_m_s``."""
    check_number("north_m", north_m, -MAX_RANGE_M, MAX_RANGE_M)
    check_number("east_m", east_m, -MAX_RANGE_M, MAX_RANGE_M)
    check_number("alt_m", alt_m, 0.0, MAX_ALTITUDE_M, low_open=True)
    check_number("speed_m_s", speed_m_s, 0.0, config.max_speed_m_s, low_open=True)


def check_velocity(config: ControllerConfig, vn_m_s: float, ve_m_s: float, vd_m_s: float) -> None:
    """The arguments of a ``velocity``: within ``max_speed_m_s`` and the climb and descent rates."""
    cfg = config
    for name, v in (("vn_m_s", vn_m_s), ("ve_m_s", ve_m_s)):
        check_number(name, v, -cfg.max_speed_m_s, cfg.max_speed_m_s)
    check_number("vd_m_s", vd_m_s, -cfg.max_climb_rate_m_s, cfg.max_descent_rate_m_s)
    if math.hypot(vn_m_s, ve_m_s) > cfg.max_speed_m_s:
        raise GuidanceError(f"velocity refused: horizontal speed {math.hypot(vn_m_s, ve_m_s):.2f} m/s "
                            f"is above max_speed_m_s ({cfg.max_speed_m_s})")


class TrackedReference:
    """The reference of the module docstring: horizontal (north, east) and altitude (up) parts."""

    def __init__(self) -> None:
        self.ref_ne_m = [0.0, 0.0]
        self.ref_vel_ne_m_s = [0.0, 0.0]
        self.ref_acc_ne_m_s2 = [0.0, 0.0]
        self.altitude_ref_m = 0.0
        self.altitude_rate_ref_m_s = 0.0
        self.altitude_acc_ref_m_s2 = 0.0

    @property
    def reference(self) -> Reference:
        """The reference now, as one :class:`~ftc_service.control.guidance.Reference`."""
        return Reference((self.ref_ne_m[0], self.ref_ne_m[1], self.altitude_ref_m),
                         (self.ref_vel_ne_m_s[0], self.ref_vel_ne_m_s[1], self.altitude_rate_ref_m_s),
                         (self.ref_acc_ne_m_s2[0], self.ref_acc_ne_m_s2[1], self.altitude_acc_ref_m_s2))

    def vel(self) -> Vec3:
        """Its velocity (north, east, up; m/s)."""
        return (self.ref_vel_ne_m_s[0], self.ref_vel_ne_m_s[1], self.altitude_rate_ref_m_s)

    def set(self, ref: Reference) -> None:
        self.set_parts(ref.pos_m, ref.vel_m_s, ref.acc_m_s2)

    def set_parts(self, pos_m: Vec3, vel_m_s: Vec3, acc_m_s2: Vec3) -> None:
        self.ref_ne_m = [pos_m[0], pos_m[1]]
        self.altitude_ref_m = pos_m[2]
        self.ref_vel_ne_m_s = [vel_m_s[0], vel_m_s[1]]
        self.altitude_rate_ref_m_s = vel_m_s[2]
        self.ref_acc_ne_m_s2 = [acc_m_s2[0], acc_m_s2[1]]
        self.altitude_acc_ref_m_s2 = acc_m_s2[2]


class GuidanceCommands:
    """The command in force (:attr:`mode`) and what it still has to do; the checks of a
    command against the flight phase are the controller's."""

    def __init__(self, config: ControllerConfig, climb_target_m: float) -> None:
        self.config = config
        self.mode = GuidanceMode.IDLE
        self.climb_target_m = climb_target_m
        self.takeoff_request: float | None = None
        self.leg: StraightLeg | None = None
        self.leg_t0 = 0.0
        self.pending_leg: tuple[Vec3, float] | None = None   # (target, speed) after the stop
        self.vel_target: Vec3 = (0.0, 0.0, 0.0)

    def set(self, mode: GuidanceMode, pending_leg: tuple[Vec3, float] | None = None,
            vel_target: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """``mode`` in force from now on: no leg flown, ``pending_leg`` to fly after the stop, ``vel_target``."""
        self.mode = mode
        self.leg = None
        self.pending_leg = pending_leg
        self.vel_target = vel_target

    def advance(self, t_s: float, dt: float, ref: TrackedReference) -> None:
        """Move ``ref`` on by ``dt`` (s), hovering: along the leg, else towards the velocity setpoint."""
        cfg = self.config
        if self.mode is GuidanceMode.GOTO and self.leg is not None:
            ref.set(self.leg.sample(t_s - self.leg_t0))
            return
        old = ref.vel()
        if old == self.vel_target and dt > 0.0:   # at the setpoint (a hold): what slew would give
            vel, acc = self.vel_target, (0.0, 0.0, 0.0)
        else:
            vel, acc = slew(old, self.vel_target, cfg.guidance_accel_m_s2, dt)
        pos = (ref.ref_ne_m[0] + 0.5 * (old[0] + vel[0]) * dt, ref.ref_ne_m[1] + 0.5 * (old[1] + vel[1]) * dt,
               ref.altitude_ref_m + 0.5 * (old[2] + vel[2]) * dt)
        if pos[2] < cfg.min_guided_altitude_m and vel[2] <= 0.0:
            pos = (pos[0], pos[1], max(pos[2], min(ref.altitude_ref_m, cfg.min_guided_altitude_m)))
            vel, acc = (vel[0], vel[1], 0.0), (acc[0], acc[1], 0.0)
        ref.set_parts(pos, vel, acc)
        if self.pending_leg is not None and vel == (0.0, 0.0, 0.0):
            target, speed = self.pending_leg
            speed = leg_speed(pos, target, speed, cfg.max_climb_rate_m_s, cfg.max_descent_rate_m_s)
            self.leg = StraightLeg(pos, target, speed, cfg.guidance_accel_m_s2)
            self.leg_t0 = t_s
            self.pending_leg = None

    def reached(self, phase: str, ref: TrackedReference, t_s: float, pos_m: Vec3 | None, vel_m_s: Vec3) -> bool:
        """Is the command done (:attr:`ftc_service.control.controller.FlightController.target_reached`)
        in ``phase``, with the reference at time ``t_s`` and the vehicle at ``pos_m``, ``vel_m_s`` (plan frame)?"""
        g = self.mode
        if g is GuidanceMode.IDLE:
            return self.takeoff_request is None
        if g is GuidanceMode.LAND:
            return phase == "landed"
        if g is GuidanceMode.TAKEOFF:
            return False
        if g is GuidanceMode.VELOCITY:
            return ref.vel() == self.vel_target
        if self.pending_leg is not None or pos_m is None:
            return False
        if g is GuidanceMode.GOTO and (self.leg is None or t_s - self.leg_t0 < self.leg.duration_s):
            return False
        if ref.vel() != (0.0, 0.0, 0.0):
            return False
        cfg = self.config
        err = math.dist(pos_m, (ref.ref_ne_m[0], ref.ref_ne_m[1], ref.altitude_ref_m))
        vx, vy, vz = vel_m_s
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        return err < cfg.waypoint_radius_m and speed < cfg.reach_speed_m_s

    def goto_state(self) -> list[float | None] | None:
        """The leg's target and speed ``[north_m, east_m, alt_m, speed_m_s]`` for the journal, or None."""
        leg = self.leg
        target = leg.end if leg is not None else (self.pending_leg[0] if self.pending_leg else None)
        speed = leg.speed_m_s if leg is not None else (self.pending_leg[1] if self.pending_leg else None)
        return None if target is None else [*target, speed]

    def restore(self, state: dict) -> None:
        """The command of a journal (:meth:`goto_state` and the rest): a leg goes on to its target from where the reference is (stopping first)."""
        self.climb_target_m = float(state["climb_target_m"])
        self.set(GuidanceMode(state["guidance"]))
        goto = state.get("goto")
        if self.mode is GuidanceMode.GOTO and goto is not None:
            self.pending_leg = ((float(goto[0]), float(goto[1]), float(goto[2])), float(goto[3]))
        elif self.mode is GuidanceMode.VELOCITY:
            vt = state["vel_target"]
            self.vel_target = (float(vt[0]), float(vt[1]), float(vt[2]))
