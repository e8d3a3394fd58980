"""The ``px4`` detector: PX4's actuator (motor) failure check on ESC current.

Re-implemented from PX4-Autopilot ``src/modules/commander/failure_detector/FailureDetector.cpp``,
``FailureDetector::updateMotorStatus`` (v1.14), and the parameters of
``failure_detector_params.c``; each rule below carries its source:

- only while armed (``vehicle_status.arming_state == ARMING_STATE_ARMED``): here, while
  the flight phase commands the motors;
- an ESC is judged only once it has reported a current above zero
  (``_motor_failure_esc_has_current``): without ESC current telemetry nothing is ever
  detected;
- the motor's command is its normalised thrust (``actuator_motors.control[i]``, NaN: 0);
  the check runs only above ``FD_ACT_MOT_THR`` (default 0.2) and calls the current too
  low below ``command * FD_ACT_MOT_C2T`` (default 2.0 A per unit of command);
- the condition must hold continuously for ``FD_ACT_MOT_TOUT`` (default 100 ms, the
  ``_motor_failure_undercurrent_start_time`` timer); then the motor's bit is set in the
  failure mask and never cleared ("the motor is stopped, so throttle < threshold");
- ``FD_ACT_EN`` (default 1) enables the check.

Differences: PX4 evaluates the check in the commander's loop on the latest
``esc_status``; here it runs on each ESC sample (the SITL's ESC_STATUS, 100 Hz by
default). PX4 also flags an ESC whose telemetry times out; octo-ftc takes no gap for
evidence, so a silent ESC is not a failed motor here. The SITL's motor draws 5.7 A at
full command (:func:`sitl.esc_status.motor_current_a`), 2.3 A at hover, so PX4's
default band applies unchanged: a stopped rotor (0 A) or a lost propeller (no drag
torque, almost no current) is flagged, a healthy one is not.

The failure mask goes to the allocation (:class:`ftc_service.control.allocation_baselines.Px4Allocation`,
``CA_FAILURE_MODE = 1``), which handles only the first failed motor.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ftc_service.control.detectors.base import Channel, DetectorInput, Verdict, VerdictKind
from ftc_service.control.detectors.simple import NoDetector
from ftc_service.control.telemetry import AttitudeSample

__all__ = ["Px4Config", "Px4Detector"]

#: PX4's FLT_EPSILON test of "has reported a current".
_CURRENT_EPS_A = 1.1920929e-07


class Px4Config(BaseModel):
    """PX4's failure detector parameters (``failure_detector_params.c``) and its failure mode."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    fd_act_en: bool = Field(True, description="FD_ACT_EN: enable the motor failure check")
    fd_act_mot_thr: Annotated[float, Field(ge=0, le=1)] = Field(
        0.2, description="FD_ACT_MOT_THR: the check runs only above this normalised command")
    fd_act_mot_c2t: Annotated[float, Field(ge=0, le=50)] = Field(
        2.0, description="FD_ACT_MOT_C2T: failed below command x this current (A per unit of command)")
    fd_act_mot_tout_ms: Annotated[int, Field(ge=10, le=10000)] = Field(
        100, description="FD_ACT_MOT_TOUT: the low current must last this long (ms)")


class Px4Detector(NoDetector):
    """PX4's motor failure check (module docstring) over ``n_motors`` ESCs."""

    name = "px4"

    def __init__(self, n_motors: int, config: Px4Config | None = None) -> None:
        super().__init__()
        self.config = config or Px4Config()
        self.n_motors = n_motors          # the airframe's motor count (PX4's actuator count)
        self.has_current = [False] * n_motors
        self.failure_mask = [False] * n_motors
        self._low_since: list[float | None] = [None] * n_motors

    def step(self, inp: DetectorInput) -> list[Verdict]:
        cfg = self.config
        esc = inp.esc
        if not cfg.fd_act_en or esc is None or esc.current_a is None:
            return []
        if not inp.motors_on:  # disarmed: the hysteresis restarts (PX4's else branch)
            self._low_since = [None] * self.n_motors
            return []
        hold_s = cfg.fd_act_mot_tout_ms * 1e-3
        new: list[int] = []
        extra: dict[int, dict[str, float]] = {}
        for i in range(self.n_motors):
            current = float(esc.current_a[i])
            if current > _CURRENT_EPS_A:
                self.has_current[i] = True
            if not self.has_current[i] or self.failure_mask[i]:
                continue
            command = float(inp.controls[i])
            thrust = abs(command) if math.isfinite(command) else 0.0
            low = thrust > cfg.fd_act_mot_thr and current < thrust * cfg.fd_act_mot_c2t
            if not low:
                self._low_since[i] = None
                continue
            since = self._low_since[i]
            if since is None:
                self._low_since[i] = esc.t_s
            elif esc.t_s - since > hold_s:
                self.failure_mask[i] = True
                new.append(i + 1)
                extra[i + 1] = {"current_a": round(current, 3), "command": round(thrust, 4),
                                "low_since_s": round(since, 6)}
        if not new:
            return []
        verdicts = [Verdict(VerdictKind.DETECTED, Channel.ESC, (m,), extra={"check": "undercurrent", **extra[m]})
                    for m in new]
        verdicts.append(Verdict(VerdictKind.ISOLATED, Channel.ESC, tuple(new),
                                extra={"failure_mask": [m for m in range(1, self.n_motors + 1)
                                                        if self.failure_mask[m - 1]]}))
        return verdicts

    def rebaseline(self, attitude: AttitudeSample | None) -> None:
        # samples across a gap do not belong together: the hold time starts again
        self._low_since = [None] * self.n_motors

    def restore(self, failed: tuple[int, ...], stuck: Mapping[int, float]) -> None:
        for m in failed:
            self.failure_mask[m - 1] = True
