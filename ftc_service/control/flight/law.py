"""The flight controller's control law around hover: the position loop and the tilt and yaw loops.

* :class:`PositionLoop`: PID on position with velocity damping gives the desired
  acceleration ``a``; the thrust vector is ``F = m (a - g e3)``. Horizontal acceleration
  is capped by ``max_tilt_deg``. The integrators live here, in acceleration units, so a
  mixer switch cannot bump them (:meth:`PositionLoop.snapshot`, :meth:`PositionLoop.restore`).
* :class:`AttitudeLoop`: the body z axis is turned towards ``-F/|F|`` with a PD law on
  the reduced-attitude error (body frame, independent of yaw), the collective thrust is
  the projection of F on the current thrust axis; yaw is held by a PD law in ``full``
  control, only damped otherwise; ``tau = I alpha + w x I w + gyroscopic term``.

:class:`FlightLaw` is the cascade: the errors of the position sample against the
reference, the position loop, then the tilt and yaw loops, or in a spinning descent the
spin axis's law (:class:`~ftc_service.control.flight.spin.SpinDescent`).
"""

from __future__ import annotations

import math

from mixers.airframe import Airframe
from ftc_service.control.flight.reference import TrackedReference
from ftc_service.control.flight.settings import ControllerConfig
from ftc_service.control.flight.spin import SpinDescent
from ftc_service.control.observer import wrap_pi

__all__ = ["AttitudeLoop", "FlightLaw", "PositionLoop", "euler_to_rotation"]


def euler_to_rotation(phi: float, theta: float, psi: float) -> tuple[float, ...]:
    """Row-major body->NED rotation matrix of ZYX Euler angles (rad), 9 floats."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    return (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,
            ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
            -st, sf * ct, cf * ct)


class PositionLoop:
    """The position loop of the module docstring, with its integrators (acceleration units, m/s^2)."""

    def __init__(self, airframe: Airframe, config: ControllerConfig) -> None:
        self.config = cfg = config
        self.mass_kg = airframe.body.mass_kg
        self.g = airframe.body.gravity_m_s2
        self._a_xy_max = self.g * math.tan(math.radians(cfg.max_tilt_deg))
        self._a_xy_spin = self.g * math.tan(math.radians(cfg.spin_max_axis_tilt_deg))
        self.integral = [0.0, 0.0, 0.0]

    def snapshot(self) -> tuple[float, float, float]:
        """The integrators' state (restore it with :meth:`restore`)."""
        return (self.integral[0], self.integral[1], self.integral[2])

    def restore(self, snap: tuple[float, float, float]) -> None:
        self.integral = list(snap)

    def force(self, dt_s: float, errors: tuple[float, ...], alt: float, climbing: bool, ff, alt_acc_m_s2: float,
              spinning: bool) -> tuple[float, float, float]:
        """The thrust vector (NED, N; ``fz < 0`` is up) for the position and velocity ``errors``
        ``(ex, ey, ez, evx, evy, evz)`` (NED), at height ``alt`` (the integrators run only above
        ``integrate_above_m``, the vertical one not while ``climbing``), with the reference's
        horizontal acceleration ``ff`` and vertical ``alt_acc_m_s2`` (up) fed forward; the tilt
        cap is the spin axis's while ``spinning``."""
        cfg = self.config
        kp, kd, ki = cfg.position_kp, cfg.position_kd, cfg.position_ki
        ex, ey, ez, evx, evy, evz = errors
        integ = self.integral
        if alt > cfg.integrate_above_m:
            lim = cfg.integral_limit_m_s2
            integ[0] = max(-lim[0], min(lim[0], integ[0] + ki[0] * ex * dt_s))
            integ[1] = max(-lim[1], min(lim[1], integ[1] + ki[1] * ey * dt_s))
            if not climbing:  # a climbing reference would wind it up (overshoot)
                integ[2] = max(-lim[2], min(lim[2], integ[2] + ki[2] * ez * dt_s))
        ax = kp[0] * ex + kd[0] * evx + integ[0] + ff[0]
        ay = kp[1] * ey + kd[1] * evy + integ[1] + ff[1]
        az = kp[2] * ez + kd[2] * evz + integ[2] - alt_acc_m_s2
        ah = math.hypot(ax, ay)
        a_xy_max = self._a_xy_spin if spinning else self._a_xy_max
        if ah > a_xy_max:
            ax *= a_xy_max / ah
            ay *= a_xy_max / ah
        amax = cfg.max_vertical_accel_m_s2
        az = max(-amax, min(amax, az))
        m = self.mass_kg
        return m * ax, m * ay, m * (az - self.g)      # NED; fz < 0 is up


class AttitudeLoop:
    """The tilt and yaw loops of the module docstring: thrust vector to wrench."""

    def __init__(self, airframe: Airframe, config: ControllerConfig) -> None:
        self.config = config
        self.ixx, self.iyy, self.izz = airframe.body.inertia_kg_m2
        self.jr = airframe.rotor.inertia_kg_m2

    def wrench(self, R: tuple[float, ...], f: tuple[float, float, float], fn: float, p: float, q: float, r: float,
               yaw: float, yaw_ref_rad: float, control_mode: str,
               omega_r: float) -> tuple[float, float, float, float]:
        """``(thrust N, tau_x, tau_y, tau_z N m)`` turning the body z axis along ``-f/fn``
        (``R`` the body->NED rotation, body rates in rad/s, ``omega_r`` the residual rotor
        speed (rad/s) of the gyroscopic term); yaw held at ``yaw_ref_rad`` in ``full`` control."""
        cfg = self.config
        fx, fy, fz = f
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
            alpha_z = akp[2] * wrap_pi(yaw_ref_rad - yaw) - akd[2] * r
        else:
            alpha_z = -cfg.yaw_damping_degraded * r
        h = self.jr * omega_r
        ixx, iyy, izz = self.ixx, self.iyy, self.izz
        tau_x = ixx * alpha_x - (iyy - izz) * q * r - h * q
        tau_y = iyy * alpha_y - (izz - ixx) * p * r + h * p
        tau_z = izz * alpha_z - (ixx - iyy) * p * q
        return thrust, tau_x, tau_y, tau_z


class FlightLaw:
    """The cascade of the module docstring, from the sample and the reference to the wrench."""

    def __init__(self, airframe: Airframe, config: ControllerConfig) -> None:
        self.position = PositionLoop(airframe, config)
        self.attitude = AttitudeLoop(airframe, config)
        self.spin = SpinDescent(airframe, config)

    def wrench(self, dt_s: float, angles: tuple[float, float, float], rates: tuple[float, float, float],
               pos_ned_m, vel_ned_m_s, ref: TrackedReference, origin_ned_m: tuple[float, float, float] | None,
               climbing: bool, yaw_ref_rad: float, control_mode: str,
               omega_r: float) -> tuple[float, float, float, float]:
        """``(thrust N, tau_x, tau_y, tau_z N m)`` for the attitude ``angles`` (roll, pitch, yaw;
        rad), body ``rates`` (rad/s) and the position sample (NED; ``None`` before the first)
        against ``ref`` (plan frame, origin ``origin_ned_m``); ``climbing``: the take-off."""
        roll, pitch, yaw = angles
        p, q, r = rates
        errors, alt = self.errors(dt_s, pos_ned_m, vel_ned_m_s, r, ref, origin_ned_m)
        spinning = self.spin.target is not None
        fx, fy, fz = self.position.force(dt_s, errors, alt, climbing, ref.ref_acc_ne_m_s2,
                                         ref.altitude_acc_ref_m_s2, spinning)
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        R = euler_to_rotation(roll, pitch, yaw)
        if spinning:
            return self.spin.wrench(dt_s, R, p, q, r, (fx / fn, fy / fn, fz / fn), fn, omega_r)
        return self.attitude.wrench(R, (fx, fy, fz), fn, p, q, r, yaw, yaw_ref_rad, control_mode, omega_r)

    def errors(self, dt_s: float, pos_ned_m, vel_ned_m_s, r: float, ref: TrackedReference,
               origin_ned_m: tuple[float, float, float] | None) -> tuple[tuple[float, ...], float]:
        """The position and velocity errors ``(ex, ey, ez, evx, evy, evz)`` (NED) of the sample
        against the reference (while spinning, horizontally averaged over a turn), and the height."""
        if pos_ned_m is None:
            return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.0
        ox, oy, oz = origin_ned_m or (0.0, 0.0, 0.0)
        rn, re_ = ref.ref_ne_m
        x, y, z = float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
        vx, vy, vz = float(vel_ned_m_s[0]), float(vel_ned_m_s[1]), float(vel_ned_m_s[2])
        if self.spin.target is not None:
            x, y, vx, vy = self.spin.average(dt_s, (x, y, vx, vy), r)
        errors = (ox + rn - x, oy + re_ - y, (oz - ref.altitude_ref_m) - z,
                  ref.ref_vel_ne_m_s[0] - vx, ref.ref_vel_ne_m_s[1] - vy, -ref.altitude_rate_ref_m_s - vz)
        return errors, oz - z
