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
  meets as far as the remaining rotors allow (DESIGN.md section 5), and the vehicle
  may turn while the tilt loop keeps the thrust axis where the position loop wants it.
* torques: ``tau = I alpha + w x I w + gyroscopic term`` (equation (2) inverted).

Phases of the flight plan: ``ground`` (motors off) -> ``takeoff`` (climb at
``climb_rate_m_s`` to the plan altitude, holding the take-off position) -> ``hover``
-> ``landing`` (descent at ``descent_rate_m_s``; ``emergency_descent_rate_m_s`` in an
emergency) -> ``landed`` (motors off).
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from mixers.airframe import Airframe
from ftc_service.observer import wrap_pi

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]


class FlightPlan(BaseModel):
    """Take off at ``takeoff_s``, hold ``altitude_m`` above the take-off point, land at ``land_s``."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    takeoff_s: NonNeg = 15.0
    altitude_m: Pos = 1.0
    land_s: Pos = 68.0

    @model_validator(mode="after")
    def _order(self) -> "FlightPlan":
        if self.land_s <= self.takeoff_s:
            raise ValueError(f"land_s ({self.land_s}) must come after takeoff_s ({self.takeoff_s})")
        return self


class ControllerConfig(BaseModel):
    """Gains and limits of the flight controller (per axis tuples are x/roll, y/pitch, z/yaw)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    attitude_kp: tuple[Pos, Pos, Pos] = Field((100.0, 100.0, 16.0), description="rad/s^2 per rad")
    attitude_kd: tuple[Pos, Pos, Pos] = Field((18.0, 18.0, 8.0), description="rad/s^2 per rad/s")
    yaw_damping_degraded: NonNeg = Field(
        4.0, description="yaw-rate damping request (rad/s^2 per rad/s) in yaw_sacrificed and emergency control")
    position_kp: tuple[NonNeg, NonNeg, NonNeg] = Field((2.0, 2.0, 6.0), description="m/s^2 per m")
    position_kd: tuple[NonNeg, NonNeg, NonNeg] = Field((2.6, 2.6, 4.5), description="m/s^2 per m/s")
    position_ki: tuple[NonNeg, NonNeg, NonNeg] = Field((0.3, 0.3, 1.5), description="m/s^2 per m s")
    integral_limit_m_s2: tuple[NonNeg, NonNeg, NonNeg] = Field(
        (1.0, 1.0, 2.5), description="bound of each integrator's acceleration")
    max_tilt_deg: Annotated[float, Field(gt=0, lt=80)] = 20.0
    max_vertical_accel_m_s2: Pos = 4.0
    climb_rate_m_s: Pos = 0.5
    climb_blend_s: Pos = Field(0.5, description="time constant of the approach to the plan altitude")
    descent_rate_m_s: Pos = 0.4
    emergency_descent_rate_m_s: Pos = 0.6
    max_spin_rate_rad_s: Pos = Field(
        6.0, description="in yaw_sacrificed control, a yaw rate beyond this starts a landing at the emergency rate")
    hover_tolerance_m: Pos = Field(0.1, description="take-off ends within this of the plan altitude")
    touchdown_altitude_m: Pos = Field(0.08, description="below this height (and slow) the vehicle is down")
    touchdown_speed_m_s: Pos = 0.2
    touchdown_time_s: Pos = Field(0.5, description="... for this long: landed, motors off")
    integrate_above_m: NonNeg = Field(0.1, description="integrators run only above this height")


def euler_to_rotation(phi: float, theta: float, psi: float) -> tuple[float, ...]:
    """Row-major body->NED rotation matrix of ZYX Euler angles (rad), 9 floats."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    return (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,
            ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
            -st, sf * ct, cf * ct)


class FlightController:
    """The cascade of the module docstring plus the flight-plan phases.

    Parameters
    ----------
    airframe
        Mass, inertia, rotor inertia.
    config
        Gains and limits.
    plan
        Take-off time, altitude, landing time.
    """

    def __init__(self, airframe: Airframe, config: ControllerConfig | None = None,
                 plan: FlightPlan | None = None) -> None:
        self.config = cfg = config or ControllerConfig()
        self.plan = plan or FlightPlan()
        self.mass_kg = airframe.body.mass_kg
        self.g = airframe.body.gravity_m_s2
        self.ixx, self.iyy, self.izz = airframe.body.inertia_kg_m2
        self.jr = airframe.rotor.inertia_kg_m2
        self._a_xy_max = self.g * math.tan(math.radians(cfg.max_tilt_deg))
        self.phase = "ground"
        self.integral = [0.0, 0.0, 0.0]
        self.origin_ned_m: tuple[float, float, float] | None = None
        self.yaw_ref_rad = 0.0
        self.altitude_ref_m = 0.0
        self.altitude_rate_ref_m_s = 0.0
        self._t_phase = 0.0
        self._alt_phase_start = 0.0
        self._descent_rate = cfg.descent_rate_m_s
        self._down_since: float | None = None

    # ----- integrators across a mixer switch ---------------------------------------
    def snapshot(self) -> tuple[float, float, float]:
        """The integrators' state (restore it with :meth:`restore`)."""
        return (self.integral[0], self.integral[1], self.integral[2])

    def restore(self, snap: tuple[float, float, float]) -> None:
        self.integral = list(snap)

    # ----- flight plan ---------------------------------------------------------------
    def altitude_of(self, pos_ned_m) -> float:
        """Height above the take-off point (m)."""
        z0 = self.origin_ned_m[2] if self.origin_ned_m is not None else 0.0
        return z0 - float(pos_ned_m[2])

    def start_landing(self, t_s: float, altitude_m: float, rate_m_s: float) -> None:
        """Begin a descent from ``altitude_m`` at ``rate_m_s`` (also the emergency descent)."""
        self.phase = "landing"
        self._t_phase = t_s
        self._alt_phase_start = max(0.0, altitude_m)
        self._descent_rate = rate_m_s
        self._down_since = None

    def update_phase(self, t_s: float, pos_ned_m, vel_ned_m_s, yaw_rad: float) -> None:
        """Advance the flight-plan phase and the altitude reference at time ``t_s``."""
        cfg, plan = self.config, self.plan
        if self.phase == "ground":
            if t_s >= plan.takeoff_s and pos_ned_m is not None and t_s < plan.land_s:
                self.origin_ned_m = (float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2]))
                self.yaw_ref_rad = yaw_rad
                self.phase = "takeoff"
                self._t_phase = t_s
                self.integral = [0.0, 0.0, 0.0]
                self.altitude_ref_m = 0.0
            return
        if self.phase == "landed" or pos_ned_m is None:
            return
        alt = self.altitude_of(pos_ned_m)
        if self.phase == "takeoff":
            # climb at climb_rate_m_s, then approach the plan altitude exponentially
            # (time constant climb_blend_s) instead of stopping the reference dead
            dt = max(0.0, t_s - self._t_phase)
            self._t_phase = t_s
            rate = min(cfg.climb_rate_m_s, (plan.altitude_m - self.altitude_ref_m) / cfg.climb_blend_s)
            self.altitude_ref_m = min(plan.altitude_m, self.altitude_ref_m + rate * dt)
            self.altitude_rate_ref_m_s = rate
            if (plan.altitude_m - self.altitude_ref_m < 0.2 * cfg.hover_tolerance_m
                    and abs(alt - plan.altitude_m) < cfg.hover_tolerance_m):
                self.phase = "hover"
            if t_s >= plan.land_s:
                self.start_landing(t_s, min(alt, self.altitude_ref_m), cfg.descent_rate_m_s)
            return
        if self.phase == "hover":
            self.altitude_ref_m, self.altitude_rate_ref_m_s = plan.altitude_m, 0.0
            if t_s >= plan.land_s:
                self.start_landing(t_s, self.altitude_ref_m, cfg.descent_rate_m_s)
            return
        if self.phase == "landing":
            ref = self._alt_phase_start - self._descent_rate * (t_s - self._t_phase)
            if ref > -0.3:
                self.altitude_ref_m, self.altitude_rate_ref_m_s = ref, -self._descent_rate
            else:
                self.altitude_ref_m, self.altitude_rate_ref_m_s = -0.3, 0.0
            slow = abs(float(vel_ned_m_s[2])) < cfg.touchdown_speed_m_s
            if alt < cfg.touchdown_altitude_m and slow:
                if self._down_since is None:
                    self._down_since = t_s
                elif t_s - self._down_since >= cfg.touchdown_time_s:
                    self.phase = "landed"
            else:
                self._down_since = None

    @property
    def motors_on(self) -> bool:
        return self.phase in ("takeoff", "hover", "landing")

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
        if pos_ned_m is None:
            ex = ey = ez = evx = evy = evz = 0.0
            alt = 0.0
        else:
            x, y, z = float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
            vx, vy, vz = float(vel_ned_m_s[0]), float(vel_ned_m_s[1]), float(vel_ned_m_s[2])
            alt = oz - z
            ex, ey, ez = ox - x, oy - y, (oz - self.altitude_ref_m) - z
            evx, evy, evz = -vx, -vy, -self.altitude_rate_ref_m_s - vz
        integ = self.integral
        if alt > cfg.integrate_above_m:
            lim = cfg.integral_limit_m_s2
            integ[0] = max(-lim[0], min(lim[0], integ[0] + ki[0] * ex * dt_s))
            integ[1] = max(-lim[1], min(lim[1], integ[1] + ki[1] * ey * dt_s))
            if self.phase != "takeoff":  # a climbing reference would wind it up (overshoot)
                integ[2] = max(-lim[2], min(lim[2], integ[2] + ki[2] * ez * dt_s))
        ax = kp[0] * ex + kd[0] * evx + integ[0]
        ay = kp[1] * ey + kd[1] * evy + integ[1]
        az = kp[2] * ez + kd[2] * evz + integ[2]
        ah = math.hypot(ax, ay)
        if ah > self._a_xy_max:
            ax *= self._a_xy_max / ah
            ay *= self._a_xy_max / ah
        amax = cfg.max_vertical_accel_m_s2
        az = max(-amax, min(amax, az))
        m = self.mass_kg
        fx, fy, fz = m * ax, m * ay, m * (az - self.g)      # NED; fz < 0 is up
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        zdx, zdy, zdz = -fx / fn, -fy / fn, -fz / fn        # desired body z axis (points down)
        R = euler_to_rotation(roll, pitch, yaw)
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
