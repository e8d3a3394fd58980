"""The spinning descent (relaxed hover) of a vehicle that lost a whole arm.

:func:`spin_targets` finds the spinning equilibria (``mixers.spin``) of the sets that
cannot hover level; :class:`SpinDescent` flies one: the spin axis is steered instead of
the thrust axis, the horizontal position is averaged over a turn, and the thrust is
held low while the spin builds up.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from mixers.airframe import Airframe
from ftc_service.control.flight.settings import ControllerConfig
from ftc_service.control.guidance import Vec3

__all__ = ["SpinDescent", "SpinTarget", "spin_targets"]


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


class SpinDescent:
    """The spinning descent in force (:attr:`target`, ``None`` when none): its spin-up and its wrench."""

    def __init__(self, airframe: Airframe, config: ControllerConfig) -> None:
        self.config = config
        self.target: SpinTarget | None = None
        self._spin_age_s = 0.0
        self._spinup_fraction = config.spinup_thrust_fraction
        self._avg_buf: deque[tuple[float, tuple[float, ...]]] = deque()
        self._avg_sum = [0.0] * 4
        self._avg_t = 0.0
        self._drag = tuple(airframe.body.drag_angular_nm_s_rad)
        self.mass_kg = airframe.body.mass_kg
        self.g = airframe.body.gravity_m_s2
        self.ixx, self.iyy, self.izz = airframe.body.inertia_kg_m2
        self.jr = airframe.rotor.inertia_kg_m2

    def start(self, altitude_m: float, target: SpinTarget) -> None:
        """Spin up into ``target`` from ``altitude_m`` (the spin-up thrust depends on the height)."""
        self.target = target
        self._spin_age_s = 0.0
        cfg = self.config
        # the reduced-thrust spin-up costs height (about 4 m from 20 m): only high enough
        span = max(1e-6, cfg.spinup_full_above_m - cfg.spin_min_altitude_m)
        depth = min(1.0, max(0.0, (altitude_m - cfg.spin_min_altitude_m) / span))
        self._spinup_fraction = 1.0 - depth * (1.0 - cfg.spinup_thrust_fraction)
        self._avg_buf.clear()
        self._avg_sum = [0.0] * 4
        self._avg_t = 0.0

    def resume(self, target: SpinTarget) -> None:
        """Fly on in ``target`` after a restart (it does not spin up again)."""
        self.target = target
        self._spin_age_s = self.config.spinup_time_s + 1.0

    def average(self, dt_s: float, sample: tuple[float, ...], r: float) -> tuple[float, ...]:
        """Horizontal position and velocity averaged over the last turn of the spin.

        The thrust's horizontal part turns with the body and moves the vehicle on a
        small circle at the spin rate (velocity amplitude ``g tan(tilt) / s``, about
        0.5 m/s); a position loop that answered it would bias the spin axis by a
        constant angle in the body frame. A moving average over one turn is a notch
        at the spin rate and its harmonics. (The vertical needs none: the thrust's
        vertical part does not turn, and a delay there would destabilise the height.)
        """
        spin = self.target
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

    def wrench(self, dt_s: float, R: tuple[float, ...], p: float, q: float, r: float, f_w: Vec3, f_n: float,
                     omega_r: float) -> tuple[float, float, float, float]:
        """The spinning descent's wrench: steer the spin axis along the desired force ``f_w`` (NED, unit).

        ``f_b`` is that direction in the body frame; the body rate across it turns it
        (``d f_b/dt = f_b x w``), so ``w_perp = k (u* x f_b)`` brings it to the
        equilibrium's ``u*``, and the rate along it is the spin. The tilt of ``u*`` grows
        with the square of the spin reached (the steady moment does), so a slow spin
        is not asked to lean far. Then ``tau = I alpha + w x I w - h (q, -p, 0) + D w``.
        """
        cfg, spin = self.config, self.target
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
