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

The parts live in :mod:`ftc_service.control.flight`: the cascade, with the position
loop and its integrators and the tilt and yaw loops (:mod:`~ftc_service.control.flight.law`),
the spinning descent (:mod:`~ftc_service.control.flight.spin`), the reference and the
guidance command shaping it (:mod:`~ftc_service.control.flight.reference`), the take-off
climb and the landing descent (:mod:`~ftc_service.control.flight.vertical`), the scripted
plan's progress (:mod:`~ftc_service.control.flight.plan`) and the settings
(:mod:`~ftc_service.control.flight.settings`); :class:`FlightController` composes them
and holds the flight phase.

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

from operator import attrgetter
from typing import Generic, TypeVar

from mixers.airframe import Airframe
from ftc_service.errors import GuidanceError
from ftc_service.control.flight.law import FlightLaw, euler_to_rotation
from ftc_service.control.flight.plan import ScriptedPlan
from ftc_service.control.flight.reference import (GuidanceCommands, TrackedReference, check_goto, check_number,
                                                  check_velocity)
from ftc_service.control.flight.settings import (DEFAULT_LAND_S, MAX_ALTITUDE_M, MAX_RANGE_M, MAX_SPEED_M_S,
                                                 ControllerConfig, FlightPlan, Waypoint)
from ftc_service.control.flight.spin import SpinTarget, spin_targets
from ftc_service.control.flight.vertical import Descent, climb
from ftc_service.control.guidance import GuidanceMode, Reference, Vec3

__all__ = ["DEFAULT_LAND_S", "MAX_ALTITUDE_M", "MAX_RANGE_M", "MAX_SPEED_M_S", "ControllerConfig", "FlightController",
           "FlightPlan", "GuidanceMode", "SpinTarget", "Waypoint", "euler_to_rotation", "spin_targets"]

T = TypeVar("T")


class _Part(Generic[T]):
    """An attribute of the controller that one of its parts (a dotted path) holds, read and written through."""

    def __init__(self, part: str, name: str) -> None:
        self.part, self.name = attrgetter(part), name

    def __get__(self, obj: object, owner: type | None = None) -> T:
        return getattr(self.part(obj), self.name)

    def __set__(self, obj: object, value: T) -> None:
        setattr(self.part(obj), self.name, value)


# Over 300 lines: the controller's public face, the five guidance commands, the three descents
# the core starts, the phase machine and the journal's state, each documented; the loops, the
# reference, the climb and descent and the plan's progress are its parts' (ftc_service/control/flight/).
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

    The controller holds the flight phase, the take-off point and heading, and the
    vehicle's latest position; its parts hold the rest, and the attributes of theirs
    that the core, the journal and the tests read are read and written through here.
    """

    # the reference tracked (plan frame), the integrators, the command and the descent in force
    ref_ne_m = _Part[list[float]]("_ref", "ref_ne_m")
    ref_vel_ne_m_s = _Part[list[float]]("_ref", "ref_vel_ne_m_s")
    ref_acc_ne_m_s2 = _Part[list[float]]("_ref", "ref_acc_ne_m_s2")
    altitude_ref_m = _Part[float]("_ref", "altitude_ref_m")
    altitude_rate_ref_m_s = _Part[float]("_ref", "altitude_rate_ref_m_s")
    altitude_acc_ref_m_s2 = _Part[float]("_ref", "altitude_acc_ref_m_s2")
    integral = _Part[list[float]]("_law.position", "integral")
    guidance = _Part[GuidanceMode]("_command", "mode")
    climb_target_m = _Part[float]("_command", "climb_target_m")
    forced_descent = _Part[bool]("_descent", "forced")   # a descent the core started: only land() is accepted
    spin = _Part[SpinTarget | None]("_law.spin", "target")   # the spinning descent in force, if any
    plan = _Part[FlightPlan | None]("_script", "plan")

    def __init__(self, airframe: Airframe, config: ControllerConfig | None = None,
                 plan: FlightPlan | None = None) -> None:
        self.config = cfg = config or ControllerConfig()
        self._script = ScriptedPlan(plan or FlightPlan())
        self._law = FlightLaw(airframe, cfg)
        self._ref = TrackedReference()
        self._command = GuidanceCommands(cfg, self.plan.altitude_m if self.plan is not None else 0.0)
        self._descent = Descent(cfg)
        self.phase = "ground"
        self.origin_ned_m: tuple[float, float, float] | None = None
        self.yaw_ref_rad = 0.0
        self._t_phase = 0.0          # time of the last reference update
        # why no take-off may start (a restart that kept a failed set the table does not
        # call controllable, docs/daemon.md "The flight-state journal"); None: allowed
        self.takeoff_hold: str | None = None
        self._pos_m: Vec3 | None = None   # the vehicle, plan frame
        self._vel_m_s: Vec3 = (0.0, 0.0, 0.0)

    # ----- integrators across a mixer switch ---------------------------------------
    def snapshot(self) -> tuple[float, float, float]:
        """The integrators' state (restore it with :meth:`restore`)."""
        return self._law.position.snapshot()

    def restore(self, snap: tuple[float, float, float]) -> None:
        self._law.position.restore(snap)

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
        return self._ref.reference

    # ----- guidance commands ---------------------------------------------------------
    def set_plan(self, plan: FlightPlan | None) -> None:
        """Fly ``plan`` from now on, or (``None``) no scripted plan: commands only.

        Without a plan the controller waits disarmed on the ground until :meth:`takeoff`.
        Airborne, dropping the plan holds where the vehicle is going to stop.
        """
        self._script.set(plan)
        if plan is None and self.phase in ("takeoff", "hover") and self.guidance is GuidanceMode.GOTO:
            self._command_hold()

    def takeoff(self, t_s: float, altitude_m: float) -> None:
        """Take off from the ground and climb to ``altitude_m`` above the take-off point.

        The take-off point (the plan frame's origin) is where the vehicle stands at the
        first take-off; it starts at the next update with a position sample.
        """
        check_number("altitude_m", altitude_m, 0.0, MAX_ALTITUDE_M, low_open=True)
        if self.takeoff_hold is not None:
            raise GuidanceError(f"take-off refused: {self.takeoff_hold}")
        if self.phase not in ("ground", "landed"):
            raise GuidanceError(f"take-off refused: the vehicle is airborne ({self.phase}); "
                                "use goto to change altitude")
        cmd = self._command
        cmd.takeoff_request = float(t_s)
        cmd.climb_target_m = float(altitude_m)
        cmd.mode = GuidanceMode.TAKEOFF

    def goto(self, t_s: float, north_m: float, east_m: float, alt_m: float, speed_m_s: float = 3.0) -> None:
        """Fly a straight leg to (``north_m``, ``east_m``, ``alt_m``) at ``speed_m_s``, then hold there.

        The leg starts from the reference (after a stop at ``guidance_accel_m_s2`` if it
        is moving); its vertical speed stays within ``max_climb_rate_m_s`` /
        ``max_descent_rate_m_s``.
        """
        self._check_airborne("goto")
        check_goto(self.config, north_m, east_m, alt_m, speed_m_s)
        self._leave_takeoff(t_s)
        self._command.set(GuidanceMode.GOTO, ((float(north_m), float(east_m), float(alt_m)), float(speed_m_s)))
        self._script.reached_since = None

    def velocity(self, t_s: float, vn_m_s: float, ve_m_s: float, vd_m_s: float) -> None:
        """Follow the velocity (north, east, down; m/s), reached at ``guidance_accel_m_s2``.

        The position reference integrates it (it never goes below ``min_guided_altitude_m``);
        the setpoint stays until the next command.
        """
        self._check_airborne("velocity")
        check_velocity(self.config, vn_m_s, ve_m_s, vd_m_s)
        self._leave_takeoff(t_s)
        self._command.set(GuidanceMode.VELOCITY, None, (float(vn_m_s), float(ve_m_s), -float(vd_m_s)))
        self._script.reached_since = None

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
            self._command.takeoff_request = None
            self._command.mode = GuidanceMode.IDLE
            return
        if self.phase in ("landing", "parachute"):
            return
        alt_ref = self._ref.altitude_ref_m
        self._begin_descent(t_s, min(alt_ref, self._pos_m[2]) if self._pos_m else alt_ref,
                            self.config.descent_rate_m_s, fast=True, forced=False)

    def start_landing(self, t_s: float, altitude_m: float, rate_m_s: float) -> None:
        """Begin a forced descent from ``altitude_m`` at ``rate_m_s`` (the core's emergency descent).

        The vehicle stops horizontally and descends at a constant rate; until it is down
        only :meth:`land` is accepted (it does not change the descent).
        """
        self._begin_descent(t_s, altitude_m, rate_m_s, fast=False, forced=True)

    def start_spin(self, t_s: float, altitude_m: float, target: SpinTarget) -> None:
        """The spinning descent of ``target`` (a whole arm lost): forced, at ``spin_descent_rate_m_s``.

        The spin axis is controlled instead of the thrust axis (module docstring); the
        spin builds up from the rate the vehicle has (its sign is kept, or ``target``'s).
        """
        self._law.spin.start(altitude_m, target)
        self._begin_descent(t_s, altitude_m, self.config.spin_descent_rate_m_s, fast=False, forced=True)

    def cut_motors(self, t_s: float) -> None:
        """Motors off in the air for good: the parachute is released (phase ``parachute``).

        The controller only waits for the touchdown (then ``landed``); every guidance
        command but :meth:`land` (which changes nothing) is refused until then.
        """
        self._begin_descent(t_s, self._ref.altitude_ref_m, self.config.emergency_descent_rate_m_s,
                            fast=False, forced=True)
        self.phase = "parachute"

    @property
    def target_reached(self) -> bool:
        """Is the command in force done?

        On the ground: nothing pending. Take-off: never (it becomes a hold at the
        altitude when the climb ends). Hold and goto: the reference has stopped at the
        target and the vehicle is within ``waypoint_radius_m`` of it, slower than
        ``reach_speed_m_s``. Velocity: the reference moves at the setpoint. Land: landed.
        """
        return self._command.reached(self.phase, self._ref, self._t_phase, self._pos_m, self._vel_m_s)

    # ----- the journal (a restarted daemon flies on) ------------------------------------------
    def phase_state(self) -> dict:
        """What :meth:`restore_phase` needs (plain JSON values): the phase, the take-off point
        (NED m), the heading and altitude references, the phase's timing, the integrators."""
        origin, descent = self.origin_ned_m, self._descent
        return {"phase": str(self.phase), "origin_ned_m": list(origin) if origin is not None else None,
                "yaw_ref_rad": self.yaw_ref_rad, "altitude_ref_m": self._ref.altitude_ref_m,
                "phase_t_s": self._t_phase, "phase_altitude_m": descent.start_altitude_m,
                "descent_rate_m_s": descent.rate_m_s, "integral": list(self._law.position.integral)}

    def restore_phase(self, state: dict) -> None:
        """Fly on in the phase of :meth:`phase_state` (no new take-off); then :meth:`restore_guidance`."""
        self.phase = state["phase"]
        origin = state["origin_ned_m"]
        self.origin_ned_m = (float(origin[0]), float(origin[1]), float(origin[2])) if origin is not None else None
        self.yaw_ref_rad = float(state["yaw_ref_rad"])
        self._ref.altitude_ref_m = float(state["altitude_ref_m"])
        self._t_phase = float(state["phase_t_s"])
        self._descent.start_altitude_m = float(state["phase_altitude_m"])
        self._descent.rate_m_s = float(state["descent_rate_m_s"])
        self._law.position.integral = [float(x) for x in state["integral"]]

    def resume_climb(self, t_s: float, altitude_m: float) -> None:
        """A take-off restored from the journal climbs on from ``altitude_m`` (where the vehicle is) at ``t_s``."""
        self._ref.altitude_ref_m = altitude_m
        self._t_phase = t_s

    def guidance_state(self) -> dict:
        """What :meth:`restore_guidance` needs (plain JSON values): the reference, the command, the plan's progress."""
        cmd, spin = self._command, self.spin
        return {"guidance": cmd.mode.value, "ref_ne_m": list(self._ref.ref_ne_m), "climb_target_m": cmd.climb_target_m,
                "goto": cmd.goto_state(), "vel_target": list(cmd.vel_target),
                "plan_next": self._script.next_index, "plan_done": self._script.done, "forced": self.forced_descent,
                "spin": None if spin is None else [spin.spin_rate_rad_s, spin.tilt_rad, spin.azimuth_rad]}

    @property
    def plan_progress(self) -> tuple[str, int]:
        """(command in force, index of the next waypoint): the journal is written when it changes."""
        return (self._command.mode.value, self._script.next_index)

    def restore_guidance(self, state: dict | None, t_s: float) -> None:
        """Fly on from :meth:`guidance_state` (after the phase and references are restored).

        A leg goes on to its target from where the reference is (stopping first); a
        spinning descent keeps its equilibrium. ``None`` (an older journal): hold.
        """
        if not state:
            return
        self._ref.ref_ne_m = [float(v) for v in state["ref_ne_m"]]
        self._ref.ref_vel_ne_m_s = [0.0, 0.0]
        self._script.next_index = int(state["plan_next"])
        self._script.done = bool(state["plan_done"])
        self._descent.forced = bool(state["forced"])
        self._command.restore(state)
        spin = state.get("spin")
        if spin is not None:
            self._law.spin.resume(SpinTarget(float(spin[0]), float(spin[1]), float(spin[2])))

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
            if climb(self.config, self._ref, self._command.climb_target_m, dt,
                     self._pos_m[2] if self._pos_m is not None else 0.0):
                self.phase = "hover"
                self._command_hold()
        elif self.phase == "hover":
            self._command.advance(t_s, dt, self._ref)
        elif self.phase == "landing":
            alt = self._pos_m[2] if self._pos_m is not None else 0.0
            if self._descent.step(t_s, dt, self._ref, self.spin is not None, alt, vel_ned_m_s):
                self.phase = "landed"
        elif self.phase == "parachute":
            alt = self._pos_m[2] if self._pos_m is not None else 0.0
            if self._descent.touched_down(t_s, alt, vel_ned_m_s):
                self.phase = "landed"

    @property
    def motors_on(self) -> bool:
        return self.phase in ("takeoff", "hover", "landing")

    # ----- internals ---------------------------------------------------------------------
    def _check_airborne(self, what: str) -> None:
        if self.phase not in ("takeoff", "hover"):
            raise GuidanceError(f"{what} refused: the vehicle is {self.phase}"
                                + (" (take off first)" if self.phase in ("ground", "landed") else ""))

    def _command_hold(self) -> None:
        self._command.set(GuidanceMode.HOLD)
        self._script.reached_since = None

    def _leave_takeoff(self, t_s: float) -> None:
        """A command during the climb ends the take-off phase where the reference is."""
        if self.phase == "takeoff":
            self.phase = "hover"
            self._ref.altitude_acc_ref_m_s2 = 0.0

    def _maybe_take_off(self, t_s: float, pos_ned_m, yaw_rad: float) -> None:
        cmd = self._command
        scripted = self.phase == "ground" and self._script.takeoff_due(t_s)
        if pos_ned_m is None or self.takeoff_hold is not None or not (scripted or cmd.takeoff_request is not None):
            return
        if scripted and cmd.takeoff_request is None:
            cmd.climb_target_m = self.plan.altitude_m  # type: ignore[union-attr]
        if self.origin_ned_m is None:
            self.origin_ned_m = (float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2]))
        here = self.plan_frame_of(pos_ned_m)
        self._ref.set(Reference((here[0], here[1], 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        self.yaw_ref_rad = yaw_rad
        self.phase = "takeoff"
        cmd.mode = GuidanceMode.TAKEOFF
        cmd.takeoff_request = None
        self._t_phase = t_s
        self._law.position.integral = [0.0, 0.0, 0.0]
        self._descent.forced = False
        self._law.spin.target = None

    def _begin_descent(self, t_s: float, altitude_m: float, rate_m_s: float, *, fast: bool, forced: bool) -> None:
        self.phase = "landing"
        self._t_phase = t_s
        self._ref.altitude_ref_m = self._descent.begin(altitude_m, rate_m_s, fast=fast, forced=forced)
        self._ref.altitude_acc_ref_m_s2 = 0.0
        self._command.set(GuidanceMode.LAND)
        self._script.done = True

    def _run_plan(self, t_s: float) -> None:
        """The scripted plan drives the guidance commands: climb, waypoints, landing."""
        script = self._script
        if script.plan is None or script.done or self.phase not in ("takeoff", "hover"):
            return
        if script.landing_due(t_s):
            alt = self._pos_m[2] if self._pos_m is not None else self._ref.altitude_ref_m
            self._begin_descent(t_s, min(alt, self._ref.altitude_ref_m), self.config.descent_rate_m_s,
                                fast=True, forced=False)
            return
        if script.waiting():
            return    # every waypoint flown: the plan only waits for its landing time
        if self.phase == "takeoff" or not self.target_reached:
            script.reached_since = None
            return
        step = script.due(t_s)
        if isinstance(step, Waypoint):
            self.goto(t_s, step.north_m, step.east_m, step.alt_m, step.speed_m_s)
        elif step == "land":
            self.land(t_s)

    # ----- the control law ---------------------------------------------------------
    def compute(self, dt_s: float, roll: float, pitch: float, yaw: float, p: float, q: float, r: float,
                pos_ned_m, vel_ned_m_s, control_mode: str, omega_r: float) -> tuple[float, float, float, float]:
        """The wrench ``(thrust N, tau_x, tau_y, tau_z N m)`` for this period.

        Angles in rad, body rates in rad/s, ``pos_ned_m``/``vel_ned_m_s`` the latest
        position sample, ``control_mode`` ``"full"``, ``"yaw_sacrificed"`` or ``"emergency"``,
        ``omega_r`` the residual rotor speed of (5) (rad/s) for the gyroscopic term.
        """
        return self._law.wrench(dt_s, (roll, pitch, yaw), (p, q, r), pos_ned_m, vel_ned_m_s, self._ref,
                                self.origin_ned_m, self.phase == "takeoff", self.yaw_ref_rad, control_mode, omega_r)
