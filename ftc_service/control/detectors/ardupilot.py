"""The ``ardupilot`` detector: ArduPilot's "motor lost" check on its own mixer outputs.

Re-implemented from ArduPilot ``libraries/AP_Motors/AP_MotorsMatrix.cpp``,
``AP_MotorsMatrix::check_for_failed_motor`` (run right after ``output_armed_stabilizing``):

- each motor's output ``_thrust_rpyt_out`` (before the limits) is low-passed with
  ``alpha = dt / (dt + 0.5)``;
- the motor with the highest filtered output is the candidate ``_motor_lost_index``
  (held while thrust boost is on);
- ``thrust_balance = highest x motors / sum`` (1 when the sum is below 0.1); at 1.5 or
  more, on a frame of 6 motors or more, the motors are no longer balanced
  (``_thrust_balanced = false``); at 1.25 or less they are balanced again;
- thrust boost ends when the throttle is below its maximum, the highest filtered output
  below 0.9 and the motors balanced.

Thrust boost itself is engaged in ArduCopter by ``Copter::thrust_loss_check``
(``ArduCopter/crash_check.cpp``, every main loop), and it reports ``Potential Thrust
Loss`` naming the lost motor candidate. Its symptoms, all at once for
``THRUST_LOSS_CHECK_TRIGGER_SEC`` (1 s, ``ArduPilotConfig.boost_after_s``): the throttle
asked for at 90 % or more (``THRUST_LOSS_CHECK_MINIMUM_THROTTLE``) or saturated
(``limit.throttle_upper``), and at least 25 %; a descent; the attitude target within
15 deg of level and the attitude error under 30 deg. The attitude target and error are
not known here (octo-ftc's controller flies): the measured tilt within 15 deg stands in
for both. The balance of the outputs plays no part in it. The verdicts: ``detected``
naming the lost motor when the balance breaks, ``isolated`` (the thrust-loss report)
when the boost engages. The mixer
(:class:`ftc_service.control.allocation_baselines.ArduPilotMixer`) never changes. The
detector also runs the integrator of ArduPilot's vertical acceleration loop
(:meth:`~ftc_service.control.allocation_baselines.ArduPilotMixer.accel_loop`), which
reads the attitude and the vertical speed of each period.

The check reads the outputs of the mixer's last call, so it judges them one control
period later than ArduPilot, which runs it in the same call.
"""

from __future__ import annotations

import math

from ftc_service.control.allocation_baselines import ArduPilotMixer
from ftc_service.control.detectors.base import Channel, DetectorInput, Verdict, VerdictKind
from ftc_service.control.detectors.simple import NoDetector

__all__ = ["ArduPilotDetector"]


class ArduPilotDetector(NoDetector):
    """ArduPilot's motor-lost check and thrust-boost trigger (module docstring).

    Parameters
    ----------
    mixer
        The :class:`ArduPilotMixer` the vehicle flies with (its outputs and boost state).
    """

    name = "ardupilot"

    def __init__(self, mixer: ArduPilotMixer) -> None:
        super().__init__()
        self.mixer = mixer
        self.config = mixer.config
        self.filtered = [0.0] * mixer.airframe.n_motors
        self._loss_since: float | None = None
        self._cos_max_tilt = math.cos(math.radians(self.config.boost_max_tilt_deg))
        self._reported: set[int] = set()

    def step(self, inp: DetectorInput) -> list[Verdict]:
        mx, cfg = self.mixer, self.config
        att = inp.attitude
        cos_tilt = math.cos(att.roll_rad) * math.cos(att.pitch_rad)
        mx.accel_loop(inp.dt_s, cos_tilt, inp.vel_down_m_s, inp.motors_on)
        if not inp.motors_on:
            self._loss_since = None
            return []
        verdicts: list[Verdict] = []
        alpha = inp.dt_s / (inp.dt_s + cfg.filter_time_constant_s)
        out = mx.outputs
        high, total = 0.0, 0.0
        n = len(self.filtered)
        for i in range(n):
            self.filtered[i] += alpha * (float(out[i]) - self.filtered[i])
            total += self.filtered[i]
            if self.filtered[i] > high:
                high = self.filtered[i]
                if not mx.thrust_boost:
                    mx.motor_lost = i
        balance = high * n / total if total > 0.1 else 1.0
        if n >= 6 and balance >= cfg.lost_balance and mx.thrust_balanced:
            mx.thrust_balanced = False
            verdicts.append(Verdict(VerdictKind.DETECTED, Channel.MIXER, (mx.motor_lost + 1,),
                                    extra={"thrust_balance": round(balance, 3)}))
        if balance <= cfg.balanced_balance and not mx.thrust_balanced:
            mx.thrust_balanced = True
        if mx.thrust_boost:
            if mx.throttle_out < 1.0 and high < 0.9 and mx.thrust_balanced:
                mx.thrust_boost = False
        elif self._thrust_loss(inp.t_s, cos_tilt):
            mx.thrust_boost = True
            lost = mx.motor_lost + 1
            if lost not in inp.failed and lost not in self._reported:
                self._reported.add(lost)
                verdicts.append(Verdict(VerdictKind.ISOLATED, Channel.MIXER, (lost,),
                                        extra={"thrust_boost": True, "thrust_balance": round(balance, 3)}))
        return verdicts

    def _thrust_loss(self, t_s: float, cos_tilt: float) -> bool:
        """``Copter::thrust_loss_check`` (module docstring): True once its symptoms have
        lasted ``boost_after_s``; the timer restarts when one of them is missing."""
        mx, cfg = self.mixer, self.config
        throttle = mx.throttle_in
        symptoms = ((throttle >= cfg.boost_min_throttle or mx.throttle_upper) and throttle >= 0.25
                    and mx.vel_up_m_s is not None and mx.vel_up_m_s < 0.0
                    and cos_tilt >= self._cos_max_tilt)
        if not symptoms:
            self._loss_since = None
            return False
        if self._loss_since is None:
            self._loss_since = t_s
        if t_s - self._loss_since >= cfg.boost_after_s - 1e-9:
            self._loss_since = None
            return True
        return False
