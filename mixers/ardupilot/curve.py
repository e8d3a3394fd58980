"""ArduPilot's multicopter thrust curve: motor PWM to thrust and back.

ArduPilot (``AP_MotorsMulticopter``) turns a motor's thrust demand ``t`` in [0, 1] into an
actuator value and then a pulse width::

    throttle = t                                         if MOT_THST_EXPO == 0
    throttle = ((e - 1) + sqrt((1 - e)^2 + 4 e t)) / (2 e)   otherwise (e = MOT_THST_EXPO)
    actuator = MOT_SPIN_MIN + (MOT_SPIN_MAX - MOT_SPIN_MIN) * throttle
    pwm_us   = MOT_PWM_MIN + (MOT_PWM_MAX - MOT_PWM_MIN) * actuator

with battery compensation off (MOT_BAT_VOLT_MAX 0: lift_max 1, battery scale 1). The
inverse, used by the physics to turn a PWM into thrust and by the autopilot backend to
read the commanded thrust off SERVO_OUTPUT_RAW, is exact: ``t = e r^2 + (1 - e) r`` with
``r`` the throttle. ``t`` is a fraction of one rotor's maximum thrust
(``Airframe.max_thrust_n``). Below MOT_SPIN_MIN (the armed idle MOT_SPIN_ARM, or a
stopped motor) ArduPilot's model gives no thrust, and so does this one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["PINNED_PARAMS", "ThrustCurve"]

#: ArduPilot's is_zero(): an expo this small is linear (the quadratic root would cancel).
_EXPO_ZERO = 1.1920929e-07


@dataclass(frozen=True)
class ThrustCurve:
    """ArduPilot's thrust curve with its parameters (defaults: the values octo-ftc pins).

    Attributes
    ----------
    pwm_min_us, pwm_max_us : MOT_PWM_MIN, MOT_PWM_MAX (microseconds)
    spin_min, spin_max : MOT_SPIN_MIN, MOT_SPIN_MAX (fractions of the PWM range)
    expo : MOT_THST_EXPO (0: thrust linear in throttle)
    """

    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0
    spin_min: float = 0.15
    spin_max: float = 0.95
    expo: float = 0.0

    def __post_init__(self) -> None:
        values = (self.pwm_min_us, self.pwm_max_us, self.spin_min, self.spin_max, self.expo)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"thrust curve: every parameter must be finite, got {values}")
        if not 0.0 < self.pwm_min_us < self.pwm_max_us:
            raise ValueError(f"thrust curve: need 0 < MOT_PWM_MIN < MOT_PWM_MAX, got "
                             f"{self.pwm_min_us:g}, {self.pwm_max_us:g}")
        if not 0.0 <= self.spin_min < self.spin_max <= 1.0:
            raise ValueError(f"thrust curve: need 0 <= MOT_SPIN_MIN < MOT_SPIN_MAX <= 1, got "
                             f"{self.spin_min:g}, {self.spin_max:g}")
        if not -1.0 <= self.expo <= 1.0:
            raise ValueError(f"thrust curve: MOT_THST_EXPO must lie in [-1, 1], got {self.expo:g}")

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> "ThrustCurve":
        """The curve from ArduPilot's parameter values (names as in PINNED_PARAMS).

        MOT_PWM_MIN / MOT_PWM_MAX of 0 mean "use RC3_MIN / RC3_MAX" on ArduPilot; that
        case is refused here, because the outputs' range is then not the motors'.
        """
        if params.get("MOT_PWM_MIN", 0.0) <= 0.0 or params.get("MOT_PWM_MAX", 0.0) <= 0.0:
            raise ValueError("thrust curve: MOT_PWM_MIN and MOT_PWM_MAX must be set (not 0); "
                             "pin them to 1000 and 2000 (docs/ardupilot.md)")
        return cls(pwm_min_us=float(params["MOT_PWM_MIN"]), pwm_max_us=float(params["MOT_PWM_MAX"]),
                   spin_min=float(params["MOT_SPIN_MIN"]), spin_max=float(params["MOT_SPIN_MAX"]),
                   expo=float(params["MOT_THST_EXPO"]))

    def _throttle_from_thrust(self, thrust: NDArray[np.float64]) -> NDArray[np.float64]:
        e = self.expo
        if abs(e) < _EXPO_ZERO:
            return thrust
        # ArduPilot's ((e - 1) + sqrt(D)) / (2 e), rationalised to 2 t / ((1 - e) + sqrt(D)):
        # the same value without the cancellation at small e.
        root = np.sqrt(np.maximum((1.0 - e) ** 2 + 4.0 * e * thrust, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            throttle = np.where(thrust > 0.0, 2.0 * thrust / ((1.0 - e) + root), 0.0)
        return np.clip(throttle, 0.0, 1.0)

    def pwm_from_thrust(self, thrust_fraction: ArrayLike) -> NDArray[np.float64]:
        """PWM (us) ArduPilot outputs for a thrust demand in [0, 1] (clipped to it)."""
        thrust = np.clip(np.asarray(thrust_fraction, dtype=float), 0.0, 1.0)
        actuator = self.spin_min + (self.spin_max - self.spin_min) * self._throttle_from_thrust(thrust)
        return np.asarray(self.pwm_min_us + (self.pwm_max_us - self.pwm_min_us) * actuator)

    def thrust_from_pwm(self, pwm_us: ArrayLike) -> NDArray[np.float64]:
        """Thrust fraction in [0, 1] of a PWM (us): the exact inverse of pwm_from_thrust.

        PWM below the MOT_SPIN_MIN point gives 0, above the MOT_SPIN_MAX point gives 1.
        """
        actuator = (np.asarray(pwm_us, dtype=float) - self.pwm_min_us) / (self.pwm_max_us - self.pwm_min_us)
        throttle = np.clip((actuator - self.spin_min) / (self.spin_max - self.spin_min), 0.0, 1.0)
        e = 0.0 if abs(self.expo) < _EXPO_ZERO else self.expo  # linear, as the forward map takes it
        return np.asarray(np.clip(e * throttle**2 + (1.0 - e) * throttle, 0.0, 1.0))

    def params(self) -> dict[str, float]:
        """These values as ArduPilot parameters, battery compensation off."""
        return {"MOT_PWM_MIN": self.pwm_min_us, "MOT_PWM_MAX": self.pwm_max_us,
                "MOT_SPIN_MIN": self.spin_min, "MOT_SPIN_MAX": self.spin_max,
                "MOT_THST_EXPO": self.expo, "MOT_BAT_VOLT_MAX": 0.0}


#: The parameter values both ends pin: ArduPilot is started with them, the physics
#: assumes them (it cannot read ArduPilot's parameters), and the autopilot backend reads
#: them back and refuses to start if they differ (docs/ardupilot.md).
PINNED_PARAMS: dict[str, float] = ThrustCurve().params()
