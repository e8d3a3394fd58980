"""ArduPilot's motor outputs as the thrusts the detector needs, paired with attitude in time.

ArduPilot reports what its mixer commanded in SERVO_OUTPUT_RAW (PWM of servo outputs
1..8 = ArduPilot motors 1..8 with SERVOk_FUNCTION 33 + k - 1, stamped ``time_usec`` since
boot) and its attitude in ATTITUDE (``time_boot_ms``, the same boot clock). The detector
compares the motion with the wrench of the command held over each period, so the two
must belong together in time: :class:`ServoPairing` hands the core a command only when
the newest motor output is at most ``max_age_s`` older than the ATTITUDE and not after it
(beyond its 1 ms resolution); a gap or a stale output is never evidence, the period is
skipped and counted (``skipped``). Outputs outside 900-2100 us (a disarmed ESC reads 0;
a wrong SERVOk_FUNCTION another range) are counted and dropped (``out_of_range``), as are
outputs that do not advance in time (``stale``) and non-finite ones (``malformed``).

PWM goes through the thrust curve ArduPilot flies with (``mixers.ardupilot.curve``,
read from its MOT_* parameters at start) to a fraction of one rotor's full thrust,
then into the airframe's numbering: ArduPilot motor k drives airframe motor
``airframe.ardupilot.motor_order[k - 1]``.
"""

from __future__ import annotations

__all__ = ["PWM_VALID_US", "ServoPairing", "ServoSample", "airframe_thrusts"]

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mixers.ardupilot.curve import ThrustCurve

#: PWM a servo output may carry and still be a motor command (us); the JSON SITL's range too.
PWM_VALID_US = (900.0, 2100.0)
#: An ATTITUDE may be this much older than the output it is paired with (time_boot_ms rounds down).
STAMP_SLACK_S = 1e-3


@dataclass(frozen=True, slots=True)
class ServoSample:
    """One SERVO_OUTPUT_RAW: boot time (s) and the PWM of servo outputs 1..8 (us)."""

    t_s: float
    pwm_us: tuple[float, ...]


def airframe_thrusts(pwm_us: Sequence[float], curve: ThrustCurve, motor_order: Sequence[int]) -> np.ndarray:
    """Thrust fractions (n,) in the airframe's numbering from ArduPilot's servo PWM 1..8."""
    fractions = np.clip(curve.thrust_from_pwm(np.asarray(pwm_us, dtype=float)), 0.0, 1.0)
    out = np.zeros(len(motor_order))   # one per airframe motor
    for k, motor in enumerate(motor_order):
        out[motor - 1] = fractions[k]
    return out


@dataclass
class ServoPairing:
    """The newest valid motor output and the periods it can be paired with (module docstring).

    Parameters
    ----------
    curve:
        ArduPilot's thrust curve (from its MOT_* parameters).
    motor_order:
        ``airframe.ardupilot.motor_order``.
    max_age_s:
        The oldest output a period may be paired with (two servo stream intervals).
    """

    curve: ThrustCurve
    motor_order: tuple[int, ...]
    max_age_s: float
    drops: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        ("out_of_range", "stale", "malformed", "skipped"), 0))
    paired: int = 0
    _last: ServoSample | None = None
    _thrusts: np.ndarray | None = None

    def add(self, sample: ServoSample) -> bool:
        """Take one output; False if it was dropped (counted)."""
        pwm = sample.pwm_us
        n = len(self.motor_order)   # the airframe's motors: the first n outputs
        if len(pwm) < n or not all(np.isfinite(pwm[:n])) or not np.isfinite(sample.t_s):
            self.drops["malformed"] += 1
            return False
        lo, hi = PWM_VALID_US
        if any(not lo <= p <= hi for p in pwm[:n]):
            self.drops["out_of_range"] += 1
            return False
        if self._last is not None and sample.t_s <= self._last.t_s:
            self.drops["stale"] += 1
            return False
        self._last = sample
        self._thrusts = airframe_thrusts(pwm[:n], self.curve, self.motor_order)
        return True

    def command_for(self, t_s: float) -> np.ndarray | None:
        """The thrusts (8, airframe numbering) held at the ATTITUDE of time ``t_s``, or None
        (counted as ``skipped``) when no output belongs to it."""
        last = self._last
        if last is None or self._thrusts is None or not t_s - self.max_age_s <= last.t_s <= t_s + STAMP_SLACK_S:
            self.drops["skipped"] += 1
            return None
        self.paired += 1
        return self._thrusts
