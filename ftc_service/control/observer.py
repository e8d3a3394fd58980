"""Super-twisting sliding-mode observer of equations (9)-(12) and residuals of (13).

x1 = [phi theta psi] is measured, x2 = [phi' theta' psi'] is estimated::

    x1_hat' = x2_hat + z1,             z1 = lambda |x1 - x1_hat|^(1/2) sign(x1 - x1_hat)
    x2_hat' = f(x1, x2_hat, tau) + z2, z2 = alpha sign(x1 - x1_hat)

with f from :class:`ftc_service.control.model.RotationalModel` and tau the torque the current
mixer commands (:class:`ftc_service.control.model.ActuatorModel`). The residuals are
``r = x - x_hat`` (13): r1..r3 on the angles, r4..r6 on their rates, the measured rates
being the Euler-angle rates of the measured body rates. Yaw is wrapped: the yaw
estimate and r3 stay in (-pi, pi].

The discrete update is explicit Euler over the interval since the last sample: the
residuals returned by :meth:`SuperTwistingObserver.update` are the one-step
innovations (measurement minus prediction), and the injections use the error at the
previous sample.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from ftc_service.control.model import RotationalModel, euler_rates_trig

__all__ = ["ObserverConfig", "SuperTwistingObserver", "wrap_pi"]

Gain = Annotated[float, Field(gt=0)]

TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to (-pi, pi] (rad)."""
    a = math.fmod(angle_rad + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


class ObserverConfig(BaseModel):
    """Gains of the super-twisting observer and what its model includes."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    lam: tuple[Gain, Gain, Gain] = Field((1.0, 1.0, 1.4), description="lambda of (10) for roll, pitch, yaw (21)")
    alpha: tuple[Gain, Gain, Gain] = Field((1.0, 1.0, 1.7), description="alpha of (10) for roll, pitch, yaw (21)")
    rotor_reaction_torque: bool = Field(
        True, description="the model's yaw torque includes Jr domega/dt of the modelled rotor speeds")
    switch_alpha_boost: Annotated[float, Field(ge=0)] = Field(
        2.0, description="right after a reconfiguration alpha is (1 + this) times larger ...")
    switch_boost_time_constant_s: Gain = Field(
        1.5, description="... and decays back with this time constant (s): the new model is least sure then")


# 16 fields: the gains of equation (21) per axis (lambda, alpha and their three-axis copies
# l1..l3, a1..a3 the period reads), the estimate x1, x2 and its error, the residuals, the
# divergence count: the observer's state, which the paper writes as one system.
class SuperTwistingObserver:
    """The observer of equations (9)-(10), gains lambda and alpha per axis (21).

    Parameters
    ----------
    model
        f of equation (2).
    lam, alpha
        Gains for roll, pitch, yaw (the paper's (21): lambda = (1, 1, 1.4),
        alpha = (1, 1, 1.7)); alpha bounds the model error it absorbs (11)-(12).
    """

    def __init__(self, model: RotationalModel, lam: Sequence[float] = (1.0, 1.0, 1.4),
                 alpha: Sequence[float] = (1.0, 1.0, 1.7)) -> None:
        self.model = model
        self.lam = tuple(float(v) for v in lam)
        self.l1, self.l2, self.l3 = self.lam
        self.alpha = tuple(float(v) for v in alpha)
        self.a1, self.a2, self.a3 = self.alpha
        self.initialised = False
        self.diverged = 0               # restarts because the estimate left the finite numbers
        self.residuals = [0.0] * 6
        self._x1 = [0.0, 0.0, 0.0]      # estimates phi, theta, psi
        self._x2 = [0.0, 0.0, 0.0]      # estimates of their rates
        self._e = [0.0, 0.0, 0.0]       # x1 - x1_hat at the last sample
        self._trig = (0.0, 1.0, 0.0, 1.0)   # sin, cos of the last measured roll, pitch (for f)

    def reset(self, roll_rad: float, pitch_rad: float, yaw_rad: float,
              p_rad_s: float, q_rad_s: float, r_rad_s: float) -> None:
        """Start (or restart) the estimate at a measured attitude and body rates."""
        self._x1 = [roll_rad, pitch_rad, wrap_pi(yaw_rad)]
        sp, cp, st, ct = math.sin(roll_rad), math.cos(roll_rad), math.sin(pitch_rad), math.cos(pitch_rad)
        self._trig = (sp, cp, st, ct)
        self._x2 = list(euler_rates_trig(sp, cp, st, ct, p_rad_s, q_rad_s, r_rad_s))
        self._e = [0.0, 0.0, 0.0]
        self.residuals = [0.0] * 6
        self.initialised = True

    def scale_alpha(self, factor: float, extra: tuple[float, float] = (0.0, 0.0)) -> None:
        """Use ``factor`` times the configured alpha, plus ``extra`` on roll and pitch (rad/s^2).

        A larger alpha absorbs a larger model error (11)-(12). Lambda follows with the
        square root of the ratio: scaling alpha by k and lambda by sqrt(k) is a pure time
        scaling of the error dynamics, so the observer converges the same way, faster.
        """
        a, lam = self.alpha, self.lam
        a1, a2, a3 = a[0] * factor + extra[0], a[1] * factor + extra[1], a[2] * factor
        self.a1, self.a2, self.a3 = a1, a2, a3
        self.l1 = lam[0] * math.sqrt(a1 / a[0])
        self.l2 = lam[1] * math.sqrt(a2 / a[1])
        self.l3 = lam[2] * math.sqrt(a3 / a[2])

    @property
    def estimate(self) -> tuple[float, ...]:
        """(phi, theta, psi, phi', theta', psi') estimates (rad, rad/s)."""
        return (*self._x1, *self._x2)

    def update(self, dt_s: float, roll_rad: float, pitch_rad: float, yaw_rad: float,
               p_rad_s: float, q_rad_s: float, r_rad_s: float,
               tau_x: float, tau_y: float, tau_z: float, omega_r: float) -> list[float]:
        """Propagate over ``dt_s`` with the torque held in that interval; return r1..r6 (13).

        Angles in rad, body rates in rad/s, torques in N m (the mean over the interval),
        ``omega_r`` the residual rotor speed of (5) in rad/s.
        """
        if not self.initialised:
            self.reset(roll_rad, pitch_rad, yaw_rad, p_rad_s, q_rad_s, r_rad_s)
            return self.residuals
        x1, x2, e = self._x1, self._x2, self._e
        v1, v2, v3 = x2
        sp, cp, st, ct = self._trig
        f1, f2, f3 = self.model.euler_accel_trig(sp, cp, st, ct, v1, v2, v3, tau_x, tau_y, tau_z, omega_r)
        e1, e2, e3 = e
        s1 = 1.0 if e1 > 0.0 else (-1.0 if e1 < 0.0 else 0.0)     # sign(e)
        s2 = 1.0 if e2 > 0.0 else (-1.0 if e2 < 0.0 else 0.0)
        s3 = 1.0 if e3 > 0.0 else (-1.0 if e3 < 0.0 else 0.0)
        y1 = x1[0] + dt_s * (v1 + self.l1 * math.sqrt(abs(e1)) * s1)
        y2 = x1[1] + dt_s * (v2 + self.l2 * math.sqrt(abs(e2)) * s2)
        y3 = x1[2] + dt_s * (v3 + self.l3 * math.sqrt(abs(e3)) * s3)
        v1 += dt_s * (f1 + self.a1 * s1)
        v2 += dt_s * (f2 + self.a2 * s2)
        v3 += dt_s * (f3 + self.a3 * s3)
        if not math.isfinite(y1 + y2 + y3 + v1 + v2 + v3):
            # the Euler model is singular at a pitch of +-90 degrees (a vehicle on its side):
            # the estimate overflowed. Start again from this measurement, or it stays
            # non-finite for good (and wrap_pi of inf raised every period after)
            self.diverged += 1
            self.reset(roll_rad, pitch_rad, yaw_rad, p_rad_s, q_rad_s, r_rad_s)
            return self.residuals
        y3 = wrap_pi(y3)
        x1[0], x1[1], x1[2] = y1, y2, y3
        x2[0], x2[1], x2[2] = v1, v2, v3
        # the measurement's sines and cosines serve its Euler rates now and f at the next sample
        sp, cp, st, ct = math.sin(roll_rad), math.cos(roll_rad), math.sin(pitch_rad), math.cos(pitch_rad)
        self._trig = (sp, cp, st, ct)
        d1, d2, d3 = euler_rates_trig(sp, cp, st, ct, p_rad_s, q_rad_s, r_rad_s)
        r1 = roll_rad - y1
        r2 = pitch_rad - y2
        r3 = wrap_pi(yaw_rad - y3)
        e[0], e[1], e[2] = r1, r2, r3
        res = [r1, r2, r3, d1 - v1, d2 - v2, d3 - v3]
        self.residuals = res
        return res
