"""Flight controller: take-off, position and altitude hold, attitude control, landing.

It produces the virtual command ``v = [u_f, tau_phi, tau_theta, tau_psi]`` (N, N m) of
equation (17) around hover, which an allocator turns into motor commands.

Cascade, all in SI units:

* position loop (NED): PID on position with velocity damping gives the desired
  acceleration ``a``; the thrust vector is ``F = m (a - g e3)``. Horizontal
  acceleration is capped by ``max_tilt_deg``. The integrators live here, in
  acceleration units, so a mixer switch cannot bump them: the core snapshots them at a
  detection and restores them at the switch (what the fault's transient wound into
  them is dropped).
* tilt ("reduced attitude") loop: the body z axis is turned towards ``-F/|F|`` with a
  PD law on the error ``e = R^T (z_b x z_d)`` (body frame, independent of yaw); the
  collective thrust is the projection of F on the current thrust axis.
* yaw: in ``full`` control a PD law holds the take-off heading; in ``yaw_sacrificed``
  and ``emergency`` control yaw only gets a rate-damping request, which the allocator
  meets as far as the remaining rotors allow (docs/mixers.md, "Laws"), and the vehicle
  may turn while the tilt loop keeps the thrust axis where the position loop wants it.
* torques: ``tau = I alpha + w x I w + gyroscopic term`` (equation (2) inverted).

The position loop tracks a reference (position, velocity and acceleration, the last
fed forward) that the guidance commands shape (:mod:`ftc_service.control.guidance`):
``takeoff``, ``goto`` (a straight leg at a speed, then a hold), ``velocity``, ``hold``,
``land``. The scripted :class:`FlightPlan` issues the same commands: climb, waypoints,
landing. Positions are in the plan frame: north and east of the take-off point,
altitude above it.

Phases: ``ground`` (motors off) -> ``takeoff`` (climb at ``climb_rate_m_s`` near the
ground, up to ``climb_fast_rate_m_s`` higher up, over the take-off position) ->
``hover`` (airborne under position control: holding, on a leg or following a
velocity) -> ``landing`` (descent at ``descent_rate_m_s`` near the ground, faster high
up; a constant ``emergency_descent_rate_m_s`` in an emergency) -> ``landed`` (motors
off). ``parachute``: the motors were cut in the air for a parachute release
(:meth:`FlightController.cut_motors`); ``landed`` once on the ground.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from mixers.airframe import Airframe
from ftc_service.errors import GuidanceError
from ftc_service.control.guidance import GuidanceMode, Reference, StraightLeg, Vec3, leg_speed, slew
from ftc_service.control.observer import wrap_pi

__all__ = ["ControllerConfig", "FlightController", "FlightPlan", "GuidanceMode", "SpinTarget", "Waypoint",
           "euler_to_rotation", "spin_targets"]

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]


#: Bounds of what a plan or a command may ask for (plan frame).
MAX_ALTITUDE_M = 50.0
MAX_SPEED_M_S = 5.0
MAX_RANGE_M = 1000.0
#: ``land_s`` of a plan without waypoints that does not give one (the paper's experiment).
DEFAULT_LAND_S = 68.0


class Waypoint(BaseModel):
    """One point of a flight plan: north/east of the take-off point, altitude above it (m)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    north_m: Annotated[float, Field(ge=-MAX_RANGE_M, le=MAX_RANGE_M)] = 0.0
    east_m: Annotated[float, Field(ge=-MAX_RANGE_M, le=MAX_RANGE_M)] = 0.0
    alt_m: Annotated[float, Field(gt=0, le=MAX_ALTITUDE_M)]
    speed_m_s: Annotated[float, Field(gt=0, le=MAX_SPEED_M_S)] = 3.0
    hold_s: NonNeg = 0.0


class FlightPlan(BaseModel):
    """The scripted flight: take off at ``takeoff_s`` to ``altitude_m``, fly ``waypoints``, land.

    Altitudes are above the take-off point. ``land_s`` (optional) starts the landing
    at that time wherever the vehicle is; without it the vehicle lands after the last
    waypoint (after its ``hold_s``). A plan without waypoints needs a landing time:
    its ``land_s`` defaults to 68 s (the paper's experiment).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    takeoff_s: NonNeg = 15.0
    altitude_m: Annotated[float, Field(gt=0, le=MAX_ALTITUDE_M)] = 1.0
    land_s: Pos | None = None
    waypoints: list[Waypoint] = Field(default_factory=list)   # a list: the journal's JSON compares equal

    @model_validator(mode="after")
    def _order(self) -> "FlightPlan":
        if self.land_s is None and not self.waypoints:
            object.__setattr__(self, "land_s", DEFAULT_LAND_S)
        if self.land_s is not None and self.land_s <= self.takeoff_s:
            raise ValueError(f"land_s ({self.land_s}) must come after takeoff_s ({self.takeoff_s})")
        return self


class ControllerConfig(BaseModel):
    """Gains and limits of the flight controller (per axis tuples are x/roll, y/pitch, z/yaw)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    attitude_kp: tuple[Pos, Pos, Pos] = Field(default=(100.0, 100.0, 16.0), description="rad/s^2 per rad")
    attitude_kd: tuple[Pos, Pos, Pos] = Field(default=(18.0, 18.0, 8.0), description="rad/s^2 per rad/s")
    yaw_damping_degraded: NonNeg = Field(
        default=4.0, description="yaw-rate damping request (rad/s^2 per rad/s) in yaw_sacrificed and emergency control")
    position_kp: tuple[NonNeg, NonNeg, NonNeg] = Field(default=(2.0, 2.0, 6.0), description="m/s^2 per m")
    position_kd: tuple[NonNeg, NonNeg, NonNeg] = Field(default=(2.6, 2.6, 4.5), description="m/s^2 per m/s")
    position_ki: tuple[NonNeg, NonNeg, NonNeg] = Field(default=(0.3, 0.3, 1.5), description="m/s^2 per m s")
    integral_limit_m_s2: tuple[NonNeg, NonNeg, NonNeg] = Field(
        default=(1.0, 1.0, 2.5), description="bound of each integrator's acceleration")
    max_tilt_deg: Annotated[float, Field(gt=0, lt=80)] = 20.0
    max_vertical_accel_m_s2: Pos = 4.0
    climb_rate_m_s: Pos = 0.5
    climb_blend_s: Pos = Field(default=0.5, description="time constant of the approach to the plan altitude")
    descent_rate_m_s: Pos = 0.4
    emergency_descent_rate_m_s: Pos = 0.6
    max_spin_rate_rad_s: Pos = Field(
        default=6.0,
        description="in yaw_sacrificed control, a yaw rate beyond this starts a landing at the emergency rate")
    hover_tolerance_m: Pos = Field(default=0.1, description="take-off ends within this of the plan altitude")
    touchdown_altitude_m: Pos = Field(default=0.08, description="below this height (and slow) the vehicle is down")
    touchdown_speed_m_s: Pos = 0.2
    touchdown_time_s: Pos = Field(default=0.5, description="... for this long: landed, motors off")
    integrate_above_m: NonNeg = Field(default=0.1, description="integrators run only above this height")
    fast_above_m: Pos = Field(
        default=3.0,
        description="climbs and normal landings run at climb_rate_m_s / descent_rate_m_s below this height, "
        "faster above it (the rate grows by 0.5 m/s per m up to the fast rates)")
    climb_fast_rate_m_s: Pos = Field(default=2.0, description="take-off climb rate high up (m/s)")
    descent_fast_rate_m_s: Pos = Field(default=1.5, description="normal landing descent rate high up (m/s)")
    max_speed_m_s: Annotated[float, Field(gt=0, le=MAX_SPEED_M_S)] = Field(
        default=MAX_SPEED_M_S, description="fastest leg or velocity command accepted (m/s)")
    max_climb_rate_m_s: Pos = Field(default=2.0, description="vertical part of a leg or velocity command, up (m/s)")
    max_descent_rate_m_s: Pos = Field(default=1.5, description="vertical part of a leg or velocity command, down (m/s)")
    guidance_accel_m_s2: Pos = Field(default=1.5, description="acceleration of the guidance references (legs, stops)")
    waypoint_radius_m: Pos = Field(default=0.5, description="a target is reached within this distance ...")
    reach_speed_m_s: Pos = Field(default=0.3, description="... and below this speed")
    min_guided_altitude_m: Pos = Field(default=0.5, description="velocity commands do not take the reference lower")
    spin_axis_gain_rad_s: Pos = Field(
        default=4.0, description="spinning descent: rate asked per rad of error of the spin axis (reduced attitude)")
    spin_rate_gain: Pos = Field(default=18.0, description="spinning descent: rad/s^2 per rad/s across the spin axis")
    spin_spinup_gain: Pos = Field(default=3.0, description="spinning descent: rad/s^2 per rad/s along the spin axis")
    spin_descent_rate_m_s: Pos = Field(default=1.0, description="spinning descent rate (m/s)")
    spin_max_axis_tilt_deg: Annotated[float, Field(gt=0, lt=45)] = Field(
        default=8.0, description="spinning descent: the position loop tilts the spin axis at most this much")
    spin_descent: bool = Field(default=True, description="fly the spinning descent where mixers.spin finds one")
    spin_descent_accel_m_s2: Pos = Field(default=0.5, description="the spinning descent's rate builds up at this")
    spinup_thrust_fraction: Annotated[float, Field(gt=0, le=1)] = Field(
        default=0.65, description="spinning descent, for spinup_time_s: at most this fraction of the weight "
        "(the pairs' upper/lower split, hence the spin-up torque, is largest at low thrust)")
    spinup_time_s: NonNeg = Field(default=1.0, description="spinning descent: how long the spin-up thrust holds")
    spin_min_altitude_m: NonNeg = Field(
        default=3.0, description="no spinning descent below this height (the best-effort descent instead)")
    spinup_full_above_m: NonNeg = Field(
        default=8.0, description="the spin-up thrust is spinup_thrust_fraction above this height, growing to the "
        "full weight at spin_min_altitude_m")
    spin_max_thrust_fraction: Annotated[float, Field(gt=0)] = Field(
        default=1.3, description="spinning descent: at most this multiple of the weight (torque margin)")


def euler_to_rotation(phi: float, theta: float, psi: float) -> tuple[float, ...]:
    """Row-major body->NED rotation matrix of ZYX Euler angles (rad), 9 floats."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    return (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,
            ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
            -st, sf * ct, cf * ct)


@dataclass(frozen=True, slots=True)
class SpinTarget:
    """A spinning equilibrium to descend in (``mixers.spin``): signed spin rate, tilt and its azimuth in the body.

    ``spin_rate_rad_s`` is the rate about the vertical (positive counter-clockwise seen
    from above); ``tilt_rad`` and ``azimuth_rad`` place the vertical in the body frame:
    ``u = (sin t cos a, sin t sin a, -cos t)``.
    """

    spin_rate_rad_s: float
    tilt_rad: float
    azimuth_rad: float

    def with_sign(self, sign: float) -> "SpinTarget":
        """The same equilibrium turning the way ``sign`` says (the steady moment does not depend on it)."""
        return SpinTarget(math.copysign(abs(self.spin_rate_rad_s), sign), self.tilt_rad, self.azimuth_rad)


def spin_targets(airframe: Airframe, table) -> dict[tuple[int, ...], SpinTarget]:
    """The spinning equilibria (``mixers.spin``) of the table's ``equilibrium_only`` sets that have one.

    Read from the shipped table of the airframe (``mixers/data/<name>.spin.json``), or
    computed once per process for another airframe (a grid search, about 0.2 s a set):
    call it at start, never in a control period.
    """
    from mixers.spin import load_spin_table

    sets = [e.failed for e in table if e.status == "equilibrium_only"]
    out = {}
    for failed, eq in load_spin_table(airframe, sets).items():
        if eq.exists:
            u = eq.up_body
            out[failed] = SpinTarget(eq.spin_rate_rad_s, math.acos(max(-1.0, min(1.0, -float(u[2])))),
                                     math.atan2(float(u[1]), float(u[0])))
    return out


class FlightController:
    """The cascade of the module docstring, its guidance commands and the scripted plan.

    Parameters
    ----------
    airframe
        Mass, inertia, rotor inertia.
    config
        Gains and limits.
    plan
        The scripted flight (:class:`FlightPlan`); default ``FlightPlan()``. Call
        :meth:`set_plan` with ``None`` to fly on commands only.

    Guidance commands (the scripted plan and a ground station use the same ones;
    positions in the plan frame, :mod:`ftc_service.control.guidance`): :meth:`takeoff`,
    :meth:`goto`, :meth:`velocity`, :meth:`hold`, :meth:`land`; :attr:`guidance` says
    which one is in force and :attr:`target_reached` whether it is done. A command the
    controller cannot follow raises :class:`~ftc_service.errors.GuidanceError` and
    changes nothing.
    """

    def __init__(self, airframe: Airframe, config: ControllerConfig | None = None,
                 plan: FlightPlan | None = None) -> None:
        self.config = cfg = config or ControllerConfig()
        self.plan: FlightPlan | None = plan or FlightPlan()
        self.mass_kg = airframe.body.mass_kg
        self.g = airframe.body.gravity_m_s2
        self.ixx, self.iyy, self.izz = airframe.body.inertia_kg_m2
        self.jr = airframe.rotor.inertia_kg_m2
        self._a_xy_max = self.g * math.tan(math.radians(cfg.max_tilt_deg))
        self._a_xy_spin = self.g * math.tan(math.radians(cfg.spin_max_axis_tilt_deg))
        self.phase = "ground"
        self.guidance = GuidanceMode.IDLE
        self.integral = [0.0, 0.0, 0.0]
        self.origin_ned_m: tuple[float, float, float] | None = None
        self.yaw_ref_rad = 0.0
        # the reference, plan frame: horizontal (north, east) and altitude (up)
        self.ref_ne_m = [0.0, 0.0]
        self.ref_vel_ne_m_s = [0.0, 0.0]
        self.ref_acc_ne_m_s2 = [0.0, 0.0]
        self.altitude_ref_m = 0.0
        self.altitude_rate_ref_m_s = 0.0
        self.altitude_acc_ref_m_s2 = 0.0
        self.climb_target_m = self.plan.altitude_m if self.plan is not None else 0.0
        self._t_phase = 0.0          # time of the last reference update
        self._alt_phase_start = 0.0  # altitude where the landing began
        self._descent_rate = cfg.descent_rate_m_s
        self._descent_fast = False   # a normal landing: faster high up
        self.forced_descent = False  # a descent the core started (emergency): only land() is accepted
        self._down_since: float | None = None
        self._takeoff_request: float | None = None
        # why no take-off may start (a restart that kept a failed set the table does not
        # call controllable, docs/daemon.md "The flight-state journal"); None: allowed
        self.takeoff_hold: str | None = None
        self._leg: StraightLeg | None = None
        self._leg_t0 = 0.0
        self._pending_leg: tuple[Vec3, float] | None = None   # (target, speed) after the stop
        self._vel_target: Vec3 = (0.0, 0.0, 0.0)
        self._pos_m: Vec3 | None = None   # the vehicle, plan frame
        self._vel_m_s: Vec3 = (0.0, 0.0, 0.0)
        self._plan_next = 0           # index of the next waypoint of the scripted plan
        self._plan_done = False
        self._reached_since: float | None = None
        self.spin: SpinTarget | None = None   # the spinning descent in force, if any
        self._spin_age_s = 0.0
        self._spinup_fraction = cfg.spinup_thrust_fraction
        self._avg_buf: deque[tuple[float, tuple[float, ...]]] = deque()
        self._avg_sum = [0.0] * 4
        self._avg_t = 0.0
        self._drag = tuple(airframe.body.drag_angular_nm_s_rad)

    # ----- integrators across a mixer switch ---------------------------------------
    def snapshot(self) -> tuple[float, float, float]:
        """The integrators' state (restore it with :meth:`restore`)."""
        return (self.integral[0], self.integral[1], self.integral[2])

    def restore(self, snap: tuple[float, float, float]) -> None:
        self.integral = list(snap)

    # ----- frames ----------------------------------------------------------------------
    def altitude_of(self, pos_ned_m) -> float:
        """Height above the take-off point (m)."""
        z0 = self.origin_ned_m[2] if self.origin_ned_m is not None else 0.0
        return z0 - float(pos_ned_m[2])

    def plan_frame_of(self, pos_ned_m) -> Vec3:
        """A local NED position (m) in the plan frame: (north, east) of the take-off point, altitude above it."""
        o = self.origin_ned_m or (0.0, 0.0, 0.0)
        return (float(pos_ned_m[0]) - o[0], float(pos_ned_m[1]) - o[1], o[2] - float(pos_ned_m[2]))

    @property
    def reference(self) -> Reference:
        """The reference the position loop tracks now (plan frame)."""
        return Reference((self.ref_ne_m[0], self.ref_ne_m[1], self.altitude_ref_m),
                         (self.ref_vel_ne_m_s[0], self.ref_vel_ne_m_s[1], self.altitude_rate_ref_m_s),
                         (self.ref_acc_ne_m_s2[0], self.ref_acc_ne_m_s2[1], self.altitude_acc_ref_m_s2))

    # ----- guidance commands ---------------------------------------------------------
    def set_plan(self, plan: FlightPlan | None) -> None:
        """Fly ``plan`` from now on, or (``None``) no scripted plan: commands only.

        Without a plan the controller waits disarmed on the ground until :meth:`takeoff`.
        Airborne, dropping the plan holds where the vehicle is going to stop.
        """
        self.plan = plan
        self._plan_next = 0
        self._plan_done = plan is None
        if plan is None and self.phase in ("takeoff", "hover") and self.guidance is GuidanceMode.GOTO:
            self._command_hold()

    def takeoff(self, t_s: float, altitude_m: float) -> None:
        """Take off from the ground and climb to ``altitude_m`` above the take-off point.

        The take-off point (the plan frame's origin) is where the vehicle stands at the
        first take-off; it starts at the next update with a position sample.
        """
        self._check_number("altitude_m", altitude_m, 0.0, MAX_ALTITUDE_M, low_open=True)
        if self.takeoff_hold is not None:
            raise GuidanceError(f"take-off refused: {self.takeoff_hold}")
        if self.phase not in ("ground", "landed"):
            raise GuidanceError(f"take-off refused: the vehicle is airborne ({self.phase}); "
                                "use goto to change altitude")
        self._takeoff_request = float(t_s)
        self.climb_target_m = float(altitude_m)
        self.guidance = GuidanceMode.TAKEOFF

    def goto(self, t_s: float, north_m: float, east_m: float, alt_m: float, speed_m_s: float = 3.0) -> None:
        """Fly a straight leg to (``north_m``, ``east_m``, ``alt_m``) at ``speed_m_s``, then hold there.

        The leg starts from the reference (after a stop at ``guidance_accel_m_s2`` if it
        is moving); its vertical speed stays within ``max_climb_rate_m_s`` /
        ``max_descent_rate_m_s``.
        """
        cfg = self.config
        self._check_airborne("goto")
        self._check_number("north_m", north_m, -MAX_RANGE_M, MAX_RANGE_M)
        self._check_number("east_m", east_m, -MAX_RANGE_M, MAX_RANGE_M)
        self._check_number("alt_m", alt_m, 0.0, MAX_ALTITUDE_M, low_open=True)
        self._check_number("speed_m_s", speed_m_s, 0.0, cfg.max_speed_m_s, low_open=True)
        self._leave_takeoff(t_s)
        self.guidance = GuidanceMode.GOTO
        self._leg = None
        self._pending_leg = ((float(north_m), float(east_m), float(alt_m)), float(speed_m_s))
        self._vel_target = (0.0, 0.0, 0.0)
        self._reached_since = None

    def velocity(self, t_s: float, vn_m_s: float, ve_m_s: float, vd_m_s: float) -> None:
        """Follow the velocity (north, east, down; m/s), reached at ``guidance_accel_m_s2``.

        The position reference integrates it (it never goes below ``min_guided_altitude_m``);
        the setpoint stays until the next command.
        """
        cfg = self.config
        self._check_airborne("velocity")
        for name, v in (("vn_m_s", vn_m_s), ("ve_m_s", ve_m_s)):
            self._check_number(name, v, -cfg.max_speed_m_s, cfg.max_speed_m_s)
        self._check_number("vd_m_s", vd_m_s, -cfg.max_climb_rate_m_s, cfg.max_descent_rate_m_s)
        if math.hypot(vn_m_s, ve_m_s) > cfg.max_speed_m_s:
            raise GuidanceError(f"velocity refused: horizontal speed {math.hypot(vn_m_s, ve_m_s):.2f} m/s "
                                f"is above max_speed_m_s ({cfg.max_speed_m_s})")
        self._leave_takeoff(t_s)
        self.guidance = GuidanceMode.VELOCITY
        self._leg = self._pending_leg = None
        self._vel_target = (float(vn_m_s), float(ve_m_s), -float(vd_m_s))
        self._reached_since = None

    def hold(self, t_s: float) -> None:
        """Stop (at ``guidance_accel_m_s2``) and hold the point where the reference stops."""
        self._check_airborne("hold")
        self._leave_takeoff(t_s)
        self._command_hold()

    def land(self, t_s: float) -> None:
        """Stop horizontally and land where the reference stops (motors off on the ground).

        The descent runs at ``descent_rate_m_s`` near the ground, faster high up
        (``descent_fast_rate_m_s``). On the ground a pending take-off is cancelled.
        """
        if self.phase in ("ground", "landed"):
            self._takeoff_request = None
            self.guidance = GuidanceMode.IDLE
            return
        if self.phase in ("landing", "parachute"):
            return
        self._begin_descent(t_s, min(self.altitude_ref_m, self._pos_m[2]) if self._pos_m else self.altitude_ref_m,
                            self.config.descent_rate_m_s, fast=True, forced=False)

    def start_landing(self, t_s: float, altitude_m: float, rate_m_s: float) -> None:
        """Begin a forced descent from ``altitude_m`` at ``rate_m_s`` (the core's emergency descent).

        The vehicle stops horizontally and descends at a constant rate; until it is down
        only :meth:`land` is accepted (it does not change the descent).
        """
        self._begin_descent(t_s, altitude_m, rate_m_s, fast=False, forced=True)

    def start_spin(self, t_s: float, altitude_m: float, target: "SpinTarget") -> None:
        """The spinning descent of ``target`` (a whole arm lost): forced, at ``spin_descent_rate_m_s``.

        The spin axis is controlled instead of the thrust axis (module docstring); the
        spin builds up from the rate the vehicle has (its sign is kept, or ``target``'s).
        """
        self.spin = target
        self._spin_age_s = 0.0
        cfg = self.config
        # the reduced-thrust spin-up costs height (about 4 m from 20 m): only high enough
        span = max(1e-6, cfg.spinup_full_above_m - cfg.spin_min_altitude_m)
        depth = min(1.0, max(0.0, (altitude_m - cfg.spin_min_altitude_m) / span))
        self._spinup_fraction = 1.0 - depth * (1.0 - cfg.spinup_thrust_fraction)
        self._avg_buf.clear()
        self._avg_sum = [0.0] * 4
        self._avg_t = 0.0
        self._begin_descent(t_s, altitude_m, self.config.spin_descent_rate_m_s, fast=False, forced=True)

    def cut_motors(self, t_s: float) -> None:
        """Motors off in the air for good: the parachute is released (phase ``parachute``).

        The controller only waits for the touchdown (then ``landed``); every guidance
        command but :meth:`land` (which changes nothing) is refused until then.
        """
        self._begin_descent(t_s, self.altitude_ref_m, self.config.emergency_descent_rate_m_s, fast=False, forced=True)
        self.phase = "parachute"

    @property
    def target_reached(self) -> bool:
        """Is the command in force done?

        On the ground: nothing pending. Take-off: never (it becomes a hold at the
        altitude when the climb ends). Hold and goto: the reference has stopped at the
        target and the vehicle is within ``waypoint_radius_m`` of it, slower than
        ``reach_speed_m_s``. Velocity: the reference moves at the setpoint. Land: landed.
        """
        g = self.guidance
        if g is GuidanceMode.IDLE:
            return self._takeoff_request is None
        if g is GuidanceMode.LAND:
            return self.phase == "landed"
        if g is GuidanceMode.TAKEOFF:
            return False
        if g is GuidanceMode.VELOCITY:
            return self._vel_ref() == self._vel_target
        if self._pending_leg is not None or self._pos_m is None:
            return False
        if g is GuidanceMode.GOTO and (self._leg is None or self._t_phase - self._leg_t0 < self._leg.duration_s):
            return False
        if self._vel_ref() != (0.0, 0.0, 0.0):
            return False
        cfg = self.config
        err = math.dist(self._pos_m, (self.ref_ne_m[0], self.ref_ne_m[1], self.altitude_ref_m))
        vx, vy, vz = self._vel_m_s
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        return err < cfg.waypoint_radius_m and speed < cfg.reach_speed_m_s

    # ----- the journal (a restarted daemon flies on) ------------------------------------------
    def guidance_state(self) -> dict:
        """What :meth:`restore_guidance` needs (plain JSON values): the reference, the command, the plan's progress."""
        leg = self._leg
        target = leg.end if leg is not None else (self._pending_leg[0] if self._pending_leg else None)
        speed = leg.speed_m_s if leg is not None else (self._pending_leg[1] if self._pending_leg else None)
        spin = self.spin
        return {"guidance": self.guidance.value, "ref_ne_m": list(self.ref_ne_m), "climb_target_m": self.climb_target_m,
                "goto": None if target is None else [*target, speed], "vel_target": list(self._vel_target),
                "plan_next": self._plan_next, "plan_done": self._plan_done, "forced": self.forced_descent,
                "spin": None if spin is None else [spin.spin_rate_rad_s, spin.tilt_rad, spin.azimuth_rad]}

    @property
    def plan_progress(self) -> tuple[str, int]:
        """(command in force, index of the next waypoint): the journal is written when it changes."""
        return (self.guidance.value, self._plan_next)

    def restore_guidance(self, state: dict | None, t_s: float) -> None:
        """Fly on from :meth:`guidance_state` (after the phase and references are restored).

        A leg goes on to its target from where the reference is (stopping first); a
        spinning descent keeps its equilibrium. ``None`` (an older journal): hold.
        """
        if not state:
            return
        self.ref_ne_m = [float(v) for v in state["ref_ne_m"]]
        self.ref_vel_ne_m_s = [0.0, 0.0]
        self.climb_target_m = float(state["climb_target_m"])
        self._plan_next = int(state["plan_next"])
        self._plan_done = bool(state["plan_done"])
        self.forced_descent = bool(state["forced"])
        self.guidance = GuidanceMode(state["guidance"])
        self._leg = None
        self._pending_leg = None
        self._vel_target = (0.0, 0.0, 0.0)
        goto = state.get("goto")
        if self.guidance is GuidanceMode.GOTO and goto is not None:
            self._pending_leg = ((float(goto[0]), float(goto[1]), float(goto[2])), float(goto[3]))
        elif self.guidance is GuidanceMode.VELOCITY:
            vt = state["vel_target"]
            self._vel_target = (float(vt[0]), float(vt[1]), float(vt[2]))
        spin = state.get("spin")
        if spin is not None:
            self.spin = SpinTarget(float(spin[0]), float(spin[1]), float(spin[2]))
            self._spin_age_s = self.config.spinup_time_s + 1.0    # a restart does not spin up again

    # ----- the references, once per period ------------------------------------------------
    def update_phase(self, t_s: float, pos_ned_m, vel_ned_m_s, yaw_rad: float) -> None:
        """Advance the scripted plan, the guidance and the references to time ``t_s``."""
        if self.phase in ("ground", "landed"):
            self._maybe_take_off(t_s, pos_ned_m, yaw_rad)
            return
        if pos_ned_m is None:
            return
        self._pos_m = self.plan_frame_of(pos_ned_m)
        self._vel_m_s = (float(vel_ned_m_s[0]), float(vel_ned_m_s[1]), -float(vel_ned_m_s[2]))
        dt = max(0.0, t_s - self._t_phase)
        self._t_phase = t_s
        self._run_plan(t_s)
        if self.phase == "takeoff":
            self._climb(t_s, dt)
        elif self.phase == "hover":
            self._advance_guidance(t_s, dt)
        elif self.phase == "landing":
            self._descend(t_s, dt, vel_ned_m_s)
        elif self.phase == "parachute":
            self._touchdown_check(t_s, vel_ned_m_s)

    @property
    def motors_on(self) -> bool:
        return self.phase in ("takeoff", "hover", "landing")

    # ----- internals ---------------------------------------------------------------------
    @staticmethod
    def _check_number(name: str, value: float, low: float, high: float, low_open: bool = False) -> None:
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise GuidanceError(f"{name} must be a finite number, not {value!r}")
        if value > high or value < low or (low_open and value == low):
            raise GuidanceError(f"{name} = {value} is out of range ({low}{', exclusive' if low_open else ''} "
                                f"to {high})")

    def _check_airborne(self, what: str) -> None:
        if self.phase not in ("takeoff", "hover"):
            raise GuidanceError(f"{what} refused: the vehicle is {self.phase}"
                                + (" (take off first)" if self.phase in ("ground", "landed") else ""))

    def _vel_ref(self) -> Vec3:
        return (self.ref_vel_ne_m_s[0], self.ref_vel_ne_m_s[1], self.altitude_rate_ref_m_s)

    def _set_ref(self, ref: Reference) -> None:
        self._set_ref_parts(ref.pos_m, ref.vel_m_s, ref.acc_m_s2)

    def _set_ref_parts(self, pos_m: Vec3, vel_m_s: Vec3, acc_m_s2: Vec3) -> None:
        self.ref_ne_m = [pos_m[0], pos_m[1]]
        self.altitude_ref_m = pos_m[2]
        self.ref_vel_ne_m_s = [vel_m_s[0], vel_m_s[1]]
        self.altitude_rate_ref_m_s = vel_m_s[2]
        self.ref_acc_ne_m_s2 = [acc_m_s2[0], acc_m_s2[1]]
        self.altitude_acc_ref_m_s2 = acc_m_s2[2]

    def _command_hold(self) -> None:
        self.guidance = GuidanceMode.HOLD
        self._leg = self._pending_leg = None
        self._vel_target = (0.0, 0.0, 0.0)
        self._reached_since = None

    def _leave_takeoff(self, t_s: float) -> None:
        """A command during the climb ends the take-off phase where the reference is."""
        if self.phase == "takeoff":
            self.phase = "hover"
            self.altitude_acc_ref_m_s2 = 0.0

    def _maybe_take_off(self, t_s: float, pos_ned_m, yaw_rad: float) -> None:
        plan = self.plan
        scripted = (plan is not None and not self._plan_done and self.phase == "ground"
                    and t_s >= plan.takeoff_s and (plan.land_s is None or t_s < plan.land_s))
        if pos_ned_m is None or self.takeoff_hold is not None or not (scripted or self._takeoff_request is not None):
            return
        if scripted and self._takeoff_request is None:
            self.climb_target_m = plan.altitude_m  # type: ignore[union-attr]
        if self.origin_ned_m is None:
            self.origin_ned_m = (float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2]))
        here = self.plan_frame_of(pos_ned_m)
        self._set_ref(Reference((here[0], here[1], 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        self.yaw_ref_rad = yaw_rad
        self.phase = "takeoff"
        self.guidance = GuidanceMode.TAKEOFF
        self._takeoff_request = None
        self._t_phase = t_s
        self.integral = [0.0, 0.0, 0.0]
        self.forced_descent = False
        self.spin = None

    def _rate_at(self, height_m: float, slow: float, fast: float) -> float:
        """Climb or descent rate at ``height_m``: ``slow`` below ``fast_above_m``, growing 0.5 m/s per m to ``fast``."""
        return min(fast, max(slow, slow + 0.5 * (height_m - self.config.fast_above_m)))

    def _climb(self, t_s: float, dt: float) -> None:
        # climb at the height's rate, then approach the target altitude exponentially
        # (time constant climb_blend_s) instead of stopping the reference dead
        cfg = self.config
        target = self.climb_target_m
        cap = self._rate_at(self.altitude_ref_m, cfg.climb_rate_m_s, cfg.climb_fast_rate_m_s)
        rate = min(cap, (target - self.altitude_ref_m) / cfg.climb_blend_s)
        self.altitude_ref_m = min(target, self.altitude_ref_m + rate * dt)
        self.altitude_rate_ref_m_s = rate
        alt = self._pos_m[2] if self._pos_m is not None else 0.0
        if target - self.altitude_ref_m < 0.2 * cfg.hover_tolerance_m and abs(alt - target) < cfg.hover_tolerance_m:
            self.phase = "hover"
            self.altitude_ref_m, self.altitude_rate_ref_m_s = target, 0.0
            self._command_hold()

    def _advance_guidance(self, t_s: float, dt: float) -> None:
        cfg = self.config
        if self.guidance is GuidanceMode.GOTO and self._leg is not None:
            self._set_ref(self._leg.sample(t_s - self._leg_t0))
            return
        old = self._vel_ref()
        if old == self._vel_target and dt > 0.0:   # at the setpoint (a hold): what slew would give
            vel, acc = self._vel_target, (0.0, 0.0, 0.0)
        else:
            vel, acc = slew(old, self._vel_target, cfg.guidance_accel_m_s2, dt)
        pos = (self.ref_ne_m[0] + 0.5 * (old[0] + vel[0]) * dt, self.ref_ne_m[1] + 0.5 * (old[1] + vel[1]) * dt,
               self.altitude_ref_m + 0.5 * (old[2] + vel[2]) * dt)
        if pos[2] < cfg.min_guided_altitude_m and vel[2] <= 0.0:
            pos = (pos[0], pos[1], max(pos[2], min(self.altitude_ref_m, cfg.min_guided_altitude_m)))
            vel, acc = (vel[0], vel[1], 0.0), (acc[0], acc[1], 0.0)
        self._set_ref_parts(pos, vel, acc)
        if self._pending_leg is not None and vel == (0.0, 0.0, 0.0):
            target, speed = self._pending_leg
            speed = leg_speed(pos, target, speed, cfg.max_climb_rate_m_s, cfg.max_descent_rate_m_s)
            self._leg = StraightLeg(pos, target, speed, cfg.guidance_accel_m_s2)
            self._leg_t0 = t_s
            self._pending_leg = None

    def _begin_descent(self, t_s: float, altitude_m: float, rate_m_s: float, *, fast: bool, forced: bool) -> None:
        self.phase = "landing"
        self.guidance = GuidanceMode.LAND
        self._t_phase = t_s
        self._alt_phase_start = max(0.0, altitude_m)
        self.altitude_ref_m = self._alt_phase_start
        self.altitude_acc_ref_m_s2 = 0.0
        self._descent_rate = rate_m_s
        self._descent_fast = fast
        self.forced_descent = forced
        self._leg = self._pending_leg = None
        self._vel_target = (0.0, 0.0, 0.0)
        self._down_since = None
        self._plan_done = True

    def _descend(self, t_s: float, dt: float, vel_ned_m_s) -> None:
        cfg = self.config
        # horizontally: stop at the guidance deceleration, hold the stop point
        (vn, ve, _), (an, ae, _) = slew((self.ref_vel_ne_m_s[0], self.ref_vel_ne_m_s[1], 0.0), (0.0, 0.0, 0.0),
                                        cfg.guidance_accel_m_s2, dt)
        self.ref_ne_m = [self.ref_ne_m[0] + 0.5 * (self.ref_vel_ne_m_s[0] + vn) * dt,
                         self.ref_ne_m[1] + 0.5 * (self.ref_vel_ne_m_s[1] + ve) * dt]
        self.ref_vel_ne_m_s, self.ref_acc_ne_m_s2 = [vn, ve], [an, ae]
        rate = self._descent_rate
        if self._descent_fast:
            rate = self._rate_at(self.altitude_ref_m, rate, max(rate, cfg.descent_fast_rate_m_s))
        if self.spin is not None:   # no step of the rate reference: it would cut the thrust at once
            rate = min(rate, -self.altitude_rate_ref_m_s + cfg.spin_descent_accel_m_s2 * dt)
        ref = self.altitude_ref_m - rate * dt
        if ref > -0.3:
            self.altitude_ref_m, self.altitude_rate_ref_m_s = ref, -rate
        else:
            self.altitude_ref_m, self.altitude_rate_ref_m_s = -0.3, 0.0
        self._touchdown_check(t_s, vel_ned_m_s)

    def _touchdown_check(self, t_s: float, vel_ned_m_s) -> None:
        """Low and slow for ``touchdown_time_s``: landed (motors off)."""
        cfg = self.config
        alt = self._pos_m[2] if self._pos_m is not None else 0.0
        slow = abs(float(vel_ned_m_s[2])) < cfg.touchdown_speed_m_s
        if alt < cfg.touchdown_altitude_m and slow:
            if self._down_since is None:
                self._down_since = t_s
            elif t_s - self._down_since >= cfg.touchdown_time_s:
                self.phase = "landed"
                self.forced_descent = False
        else:
            self._down_since = None

    def _run_plan(self, t_s: float) -> None:
        """The scripted plan drives the guidance commands: climb, waypoints, landing."""
        plan = self.plan
        if plan is None or self._plan_done or self.phase not in ("takeoff", "hover"):
            return
        if plan.land_s is not None and t_s >= plan.land_s:
            alt = self._pos_m[2] if self._pos_m is not None else self.altitude_ref_m
            self._begin_descent(t_s, min(alt, self.altitude_ref_m), self.config.descent_rate_m_s,
                                fast=True, forced=False)
            return
        if plan.land_s is not None and self._plan_next >= len(plan.waypoints):
            return    # every waypoint flown: the plan only waits for its landing time
        if self.phase == "takeoff" or not self.target_reached:
            self._reached_since = None
            return
        if self._reached_since is None:
            self._reached_since = t_s
        if self._plan_next > 0 and t_s - self._reached_since < plan.waypoints[self._plan_next - 1].hold_s:
            return
        if self._plan_next < len(plan.waypoints):
            wp = plan.waypoints[self._plan_next]
            self._plan_next += 1
            self.goto(t_s, wp.north_m, wp.east_m, wp.alt_m, wp.speed_m_s)
        elif plan.land_s is None:
            self.land(t_s)

    # ----- the control law ---------------------------------------------------------
    def compute(self, dt_s: float, roll: float, pitch: float, yaw: float, p: float, q: float, r: float,
                pos_ned_m, vel_ned_m_s, control_mode: str, omega_r: float) -> tuple[float, float, float, float]:
        """The wrench ``(thrust N, tau_x, tau_y, tau_z N m)`` for this period.

        Angles in rad, body rates in rad/s, ``pos_ned_m``/``vel_ned_m_s`` the latest
        position sample, ``control_mode`` ``"full"``, ``"yaw_sacrificed"`` or ``"emergency"``,
        ``omega_r`` the residual rotor speed of (5) (rad/s) for the gyroscopic term.
        """
        cfg = self.config
        kp, kd, ki = cfg.position_kp, cfg.position_kd, cfg.position_ki
        ox, oy, oz = self.origin_ned_m or (0.0, 0.0, 0.0)
        rn, re_ = self.ref_ne_m
        if pos_ned_m is None:
            ex = ey = ez = evx = evy = evz = 0.0
            alt = 0.0
        else:
            x, y, z = float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
            vx, vy, vz = float(vel_ned_m_s[0]), float(vel_ned_m_s[1]), float(vel_ned_m_s[2])
            if self.spin is not None:
                x, y, vx, vy = self._spin_average(dt_s, (x, y, vx, vy), r)
            alt = oz - z
            ex, ey, ez = ox + rn - x, oy + re_ - y, (oz - self.altitude_ref_m) - z
            evx, evy = self.ref_vel_ne_m_s[0] - vx, self.ref_vel_ne_m_s[1] - vy
            evz = -self.altitude_rate_ref_m_s - vz
        integ = self.integral
        if alt > cfg.integrate_above_m:
            lim = cfg.integral_limit_m_s2
            integ[0] = max(-lim[0], min(lim[0], integ[0] + ki[0] * ex * dt_s))
            integ[1] = max(-lim[1], min(lim[1], integ[1] + ki[1] * ey * dt_s))
            if self.phase != "takeoff":  # a climbing reference would wind it up (overshoot)
                integ[2] = max(-lim[2], min(lim[2], integ[2] + ki[2] * ez * dt_s))
        ff = self.ref_acc_ne_m_s2   # the reference's acceleration, fed forward (legs at speed)
        ax = kp[0] * ex + kd[0] * evx + integ[0] + ff[0]
        ay = kp[1] * ey + kd[1] * evy + integ[1] + ff[1]
        az = kp[2] * ez + kd[2] * evz + integ[2] - self.altitude_acc_ref_m_s2
        ah = math.hypot(ax, ay)
        a_xy_max = self._a_xy_max if self.spin is None else self._a_xy_spin
        if ah > a_xy_max:
            ax *= a_xy_max / ah
            ay *= a_xy_max / ah
        amax = cfg.max_vertical_accel_m_s2
        az = max(-amax, min(amax, az))
        m = self.mass_kg
        fx, fy, fz = m * ax, m * ay, m * (az - self.g)      # NED; fz < 0 is up
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        R = euler_to_rotation(roll, pitch, yaw)
        if self.spin is not None:
            return self._spin_wrench(dt_s, R, p, q, r, (fx / fn, fy / fn, fz / fn), fn, omega_r)
        zdx, zdy, zdz = -fx / fn, -fy / fn, -fz / fn        # desired body z axis (points down)
        zbx, zby, zbz = R[2], R[5], R[8]
        thrust = max(0.0, fn * (zbx * zdx + zby * zdy + zbz * zdz))
        # rotation axis taking z_b to z_d, in the world frame, then in the body frame
        kx = zby * zdz - zbz * zdy
        ky = zbz * zdx - zbx * zdz
        kz = zbx * zdy - zby * zdx
        ebx = R[0] * kx + R[3] * ky + R[6] * kz
        eby = R[1] * kx + R[4] * ky + R[7] * kz
        akp, akd = cfg.attitude_kp, cfg.attitude_kd
        alpha_x = akp[0] * ebx - akd[0] * p
        alpha_y = akp[1] * eby - akd[1] * q
        if control_mode == "full":
            alpha_z = akp[2] * wrap_pi(self.yaw_ref_rad - yaw) - akd[2] * r
        else:
            alpha_z = -cfg.yaw_damping_degraded * r
        h = self.jr * omega_r
        ixx, iyy, izz = self.ixx, self.iyy, self.izz
        tau_x = ixx * alpha_x - (iyy - izz) * q * r - h * q
        tau_y = iyy * alpha_y - (izz - ixx) * p * r + h * p
        tau_z = izz * alpha_z - (ixx - iyy) * p * q
        return thrust, tau_x, tau_y, tau_z

    def _spin_average(self, dt_s: float, sample: tuple[float, ...], r: float) -> tuple[float, ...]:
        """Horizontal position and velocity averaged over the last turn of the spin.

        The thrust's horizontal part turns with the body and moves the vehicle on a
        small circle at the spin rate (velocity amplitude ``g tan(tilt) / s``, about
        0.5 m/s); a position loop that answered it would bias the spin axis by a
        constant angle in the body frame. A moving average over one turn is a notch
        at the spin rate and its harmonics. (The vertical needs none: the thrust's
        vertical part does not turn, and a delay there would destabilise the height.)
        """
        spin = self.spin
        assert spin is not None
        window = 2.0 * math.pi / max(abs(r), 0.5 * abs(spin.spin_rate_rad_s), 1.0)
        buf, sums = self._avg_buf, self._avg_sum
        self._avg_t += dt_s
        buf.append((self._avg_t, sample))
        for i in range(4):
            sums[i] += sample[i]
        while len(buf) > 1 and buf[0][0] <= self._avg_t - window:
            _, old = buf.popleft()
            for i in range(4):
                sums[i] -= old[i]
        n = len(buf)
        return tuple(v / n for v in sums)

    def _spin_wrench(self, dt_s: float, R: tuple[float, ...], p: float, q: float, r: float, f_w: Vec3, f_n: float,
                     omega_r: float) -> tuple[float, float, float, float]:
        """The spinning descent's wrench: steer the spin axis along the desired force ``f_w`` (NED, unit).

        ``f_b`` is that direction in the body frame; the body rate across it turns it
        (``d f_b/dt = f_b x w``), so ``w_perp = k (u* x f_b)`` brings it to the
        equilibrium's ``u*``, and the rate along it is the spin. The tilt of ``u*`` grows
        with the square of the spin reached (the steady moment does), so a slow spin
        is not asked to lean far. Then ``tau = I alpha + w x I w - h (q, -p, 0) + D w``.
        """
        cfg, spin = self.config, self.spin
        assert spin is not None
        self._spin_age_s += dt_s
        fb = (R[0] * f_w[0] + R[3] * f_w[1] + R[6] * f_w[2],
              R[1] * f_w[0] + R[4] * f_w[1] + R[7] * f_w[2],
              R[2] * f_w[0] + R[5] * f_w[1] + R[8] * f_w[2])
        s_meas = p * fb[0] + q * fb[1] + r * fb[2]
        k = min(1.0, max(0.0, s_meas / spin.spin_rate_rad_s) ** 2)
        tilt = k * spin.tilt_rad
        st = math.sin(tilt)
        u = (st * math.cos(spin.azimuth_rad), st * math.sin(spin.azimuth_rad), -math.cos(tilt))
        ku = cfg.spin_axis_gain_rad_s
        wd = (ku * (u[1] * fb[2] - u[2] * fb[1]) + spin.spin_rate_rad_s * fb[0],
              ku * (u[2] * fb[0] - u[0] * fb[2]) + spin.spin_rate_rad_s * fb[1],
              ku * (u[0] * fb[1] - u[1] * fb[0]) + spin.spin_rate_rad_s * fb[2])
        e = (wd[0] - p, wd[1] - q, wd[2] - r)
        e_along = e[0] * fb[0] + e[1] * fb[1] + e[2] * fb[2]
        kw, ks = cfg.spin_rate_gain, cfg.spin_spinup_gain
        alpha = tuple(kw * (e[i] - e_along * fb[i]) + ks * e_along * fb[i] for i in range(3))
        h = self.jr * omega_r
        ixx, iyy, izz = self.ixx, self.iyy, self.izz
        dx, dy, dz = self._drag
        tau_x = ixx * alpha[0] - (iyy - izz) * q * r - h * q + dx * p
        tau_y = iyy * alpha[1] - (izz - ixx) * p * r + h * p + dy * q
        tau_z = izz * alpha[2] - (ixx - iyy) * p * q + dz * r
        # for spinup_time_s after the switch at most spinup_thrust_fraction of the weight
        # (the spin-up torque is largest there), then within 0.5 s up to spin_max_thrust_fraction
        blend = min(1.0, max(0.0, (self._spin_age_s - cfg.spinup_time_s) / 0.5))
        frac = self._spinup_fraction + blend * (cfg.spin_max_thrust_fraction - self._spinup_fraction)
        thrust = min(f_n / max(0.5, -fb[2]), frac * self.mass_kg * self.g)
        return thrust, tau_x, tau_y, tau_z
