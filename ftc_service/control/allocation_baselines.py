"""The autopilots' allocations, re-implemented from their sources: PX4's and ArduPilot's.

Both work on normalised motor commands (0..1, the thrust fraction this project sends)
and take the controller's wrench ``v = [thrust N, tau_x, tau_y, tau_z N m]`` through the
pseudo-inverse of the fault-free effectiveness matrix, so that without saturation they
give what octo-ftc's nominal law gives; they differ in what they do at the limits and
after a failure.

:class:`Px4Allocation` (detector ``px4``): PX4-Autopilot
``src/modules/control_allocator/ControlAllocator.cpp`` with ``CA_FAILURE_MODE = 1``
(``FailureMode::REMOVE_FIRST_FAILING_MOTOR``, ``ControlAllocator::check_for_motor_failures``):
when the failure detector's mask changes, and only if no failure is handled yet and the
mask holds exactly one motor, that motor's column of the effectiveness matrix is zeroed
and the pseudo-inverse recomputed (``update_effectiveness_matrix_if_needed(MOTOR_ACTIVATION_UPDATE)``);
a later failure is reported and left untouched. The nine pseudo-inverses (no failure,
each single motor) are computed at start. Saturation is handled as PX4's multicopter
default, ``ControlAllocationSequentialDesaturation::mixAirmodeDisabled``
(``src/lib/control_allocation/control_allocation/ControlAllocationSequentialDesaturation.cpp``):
roll, pitch and thrust first, thrust only ever reduced to unsaturate, roll then pitch
reduced if needed, then yaw mixed on its own (``mixYaw``) with a 15 % margin above the
top (``MINIMUM_YAW_MARGIN``) and thrust reduced again.

:class:`ArduPilotMixer` (detector ``ardupilot``): ArduPilot
``libraries/AP_Motors/AP_MotorsMatrix.cpp``, ``AP_MotorsMatrix::output_armed_stabilizing``:
roll and pitch first, yaw limited to the room the motors have left (at least
``MOT_YAW_HEADROOM``, 50 % under thrust boost), throttle last; under thrust boost the lost
motor is left out of the limits (``_motor_lost_index``), blended in and out with
``_thrust_boost_ratio``. The matrix never changes.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from mixers.airframe import Airframe
from mixers.arrays import FloatArray
from mixers.bank import LawBank
from mixers.effectiveness import effectiveness_matrix, hover_wrench
from ftc_service.control.allocation import Plan, Reconfiguration
from ftc_service.control.events import Event
from ftc_service.control.modes import ControlMode, TableStatus

__all__ = ["ArduPilotConfig", "ArduPilotMixer", "Px4Allocation"]

#: ControlAllocationSequentialDesaturation.hpp: yaw may use this much of the range above the top.
MINIMUM_YAW_MARGIN = 0.15


def _command_mix(airframe: Airframe, removed: tuple[int, ...] = ()) -> FloatArray:
    """Pseudo-inverse (8, 4) of the effectiveness per unit of command, ``removed`` columns zeroed."""
    B = effectiveness_matrix(airframe, ()) * airframe.max_thrust_n
    for m in removed:
        B[:, m - 1] = 0.0
    return np.linalg.pinv(B).astype(np.float64, copy=False)


class Px4Allocation:
    """PX4's pseudo-inverse allocation with ``CA_FAILURE_MODE = 1`` (module docstring)."""

    name = "px4_pinv"
    law = None   # its own pseudo-inverses, no law of the bank

    def __init__(self, airframe: Airframe, laws: LawBank) -> None:
        self.airframe = airframe
        self.laws = laws
        self._mix: dict[tuple[int, ...], FloatArray] = {(): _command_mix(airframe)}
        for m in range(1, airframe.n_motors + 1):
            self._mix[(m,)] = _command_mix(airframe, (m,))
        hover = hover_wrench(airframe)
        self._hover = {k: np.clip(self._allocate(mix, hover), 0.0, 1.0) for k, mix in self._mix.items()}
        self.handled: tuple[int, ...] = ()
        self.mix = self._mix[()]

    def plan(self, failed: tuple[int, ...], status: TableStatus) -> Plan:
        if not self.handled and len(failed) == 1:
            return Plan(ControlMode.FULL)
        why = ("CA_FAILURE_MODE=1 handles the first failed motor only" if self.handled
               else "CA_FAILURE_MODE=1 handles a failure of exactly one motor")
        return Plan(ControlMode.FULL, switches=False, reason=why)

    def configure(self, t_s: float, recon: Reconfiguration, stuck_rad_s: Mapping[int, float],
                  events: list[Event]) -> ControlMode:
        if recon.switched and not self.handled and len(recon.failed) == 1:
            self.handled = recon.failed
            self.mix = self._mix[self.handled]
        return ControlMode.FULL

    def allocate(self, v: FloatArray, stuck_rad_s: Mapping[int, float]) -> FloatArray:
        return np.clip(self._allocate(self.mix, v), 0.0, 1.0)

    @staticmethod
    def _allocate(mix: FloatArray, v: FloatArray) -> FloatArray:
        """``mixAirmodeDisabled``: thrust, roll, pitch; desaturate; then yaw on its own."""
        thrust, roll, pitch, yaw = mix[:, 0], mix[:, 1], mix[:, 2], mix[:, 3]
        u = mix[:, :3] @ v[:3]
        _desaturate(u, thrust, reduce_only=True)   # never increase thrust to unsaturate
        _desaturate(u, roll)
        _desaturate(u, pitch)
        u += yaw * v[3]                            # mixYaw
        _desaturate(u, yaw, top=1.0 + MINIMUM_YAW_MARGIN)
        _desaturate(u, thrust, reduce_only=True)
        return u

    def observe_rpm(self, omega_rad_s: FloatArray) -> Mapping[int, float]:
        return {}

    def fallback(self, failed: tuple[int, ...]) -> FloatArray:
        return self._hover[self.handled]

    def hover_commands(self) -> FloatArray:
        return self._hover[self.handled].copy()


def _desaturation_gain(u: FloatArray, d: FloatArray, top: float) -> float:
    """``computeDesaturationGain``: the shift along ``d`` that reduces the saturation most."""
    k_min = k_max = 0.0
    for i in range(u.size):
        di = d[i]
        if abs(di) < 1.1920929e-07:
            continue
        if u[i] < 0.0:
            k = -u[i] / di
            k_min, k_max = min(k, k_min), max(k, k_max)
        if u[i] > top:
            k = (top - u[i]) / di
            k_min, k_max = min(k, k_min), max(k, k_max)
    return k_min + k_max


def _desaturate(u: FloatArray, d: FloatArray, reduce_only: bool = False, top: float = 1.0) -> None:
    """``desaturateActuators`` in place: shift along ``d``, then half the remaining gain again.

    ``reduce_only`` (PX4's ``increase_only`` on the -z thrust axis): never a positive shift
    along ``d``, i.e. thrust is only ever reduced.
    """
    for scale in (1.0, 0.5):
        k = scale * _desaturation_gain(u, d, top)
        if reduce_only and k > 0.0:
            return
        u += k * d


class ArduPilotConfig(BaseModel):
    """ArduPilot's mixer and motor-loss parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mot_yaw_headroom: Annotated[int, Field(ge=0, le=500)] = Field(
        200, description="MOT_YAW_HEADROOM: yaw always gets at least this much (x 0.001 of the range)")
    thr_mix_max: Annotated[float, Field(ge=0.5, le=0.9)] = Field(
        0.5, description="ATC_THR_MIX_MAX: throttle may be raised towards hover by this share for attitude")
    filter_time_constant_s: Annotated[float, Field(gt=0)] = Field(
        0.5, description="check_for_failed_motor: low-pass of each motor's output (alpha = dt / (dt + 0.5))")
    lost_balance: Annotated[float, Field(gt=1)] = Field(
        1.5, description="thrust balance (highest filtered output x motors / sum) that marks a motor lost")
    balanced_balance: Annotated[float, Field(gt=1)] = Field(
        1.25, description="... and at or below which the motors are balanced again")
    boost_after_s: Annotated[float, Field(ge=0)] = Field(
        1.0, description="the thrust-loss symptoms must last this long before the thrust boost (THRUST_LOSS_CHECK_TRIGGER_SEC)")
    boost_ramp_s: Annotated[float, Field(gt=0)] = Field(
        1.0, description="_thrust_boost_ratio goes from 0 to 1 (and back) in this time")
    boost_min_throttle: Annotated[float, Field(ge=0, le=1)] = Field(
        0.9, description="THRUST_LOSS_CHECK_MINIMUM_THROTTLE: the boost needs the throttle in this high (or "
        "saturated) ...")
    boost_max_tilt_deg: Annotated[float, Field(gt=0, le=90)] = Field(
        15.0, description="... the vehicle within this tilt (THRUST_LOSS_CHECK_ANGLE_DEVIATION_CD) and descending")
    accel_z_i: Annotated[float, Field(ge=0)] = Field(
        1.0, description="PSC_ACCZ_I: integrator of the vertical acceleration loop (x 0.001 throttle per "
        "cm/s^2 s); 0 turns the loop off")
    accel_z_imax: Annotated[float, Field(ge=0, le=1000)] = Field(
        800.0, description="PSC_ACCZ_IMAX: bound of that integrator (x 0.001 of the throttle range)")
    attitude_gain: Annotated[float, Field(ge=0.3, le=1.5)] = Field(
        0.8, description="the roll and pitch moments of octo-ftc's tilt loop are scaled by this before the "
        "mixer: ArduPilot's attitude loop is softer on this airframe (fitted to real ArduCopter, docs/core.md)")
    rate_i_time_s: Annotated[float, Field(ge=0, le=10)] = Field(
        1.0, description="ATC_RAT_RLL_P / ATC_RAT_RLL_I (0.135 / 0.135: 1 s): the roll and pitch moments are "
        "integrated with this time constant and added, as ArduPilot's rate integrator makes up a persistent "
        "moment deficit; 0 turns it off")
    rate_imax: Annotated[float, Field(ge=0, le=1)] = Field(
        0.5, description="ATC_RAT_RLL_IMAX / _PIT_IMAX: bound of that integrator (roll and pitch inputs, -1 to 1)")


# Over 15 fields: a model of ArduPilot's AP_MotorsMatrix, it mirrors that class's state (the
# normalised factors, the throttle limits, the thrust boost with its ramp, the outputs the
# motor-lost check reads) so that each line can be read against the C++.
class ArduPilotMixer:
    """ArduPilot's matrix mixer with priorities and thrust boost (module docstring).

    The boost state (:attr:`thrust_boost`, :attr:`motor_lost`) is set by the motor-lost
    check (:class:`ftc_service.control.detectors.ardupilot.ArduPilotDetector`), which reads the
    mixer's own outputs (:attr:`outputs`, before the limits) and :attr:`throttle_upper`.
    """

    name = "ardupilot_matrix"
    law = None   # its own matrix mixer, no law of the bank

    def __init__(self, airframe: Airframe, laws: LawBank, config: ArduPilotConfig | None = None,
                 control_period_s: float = 0.005) -> None:
        self.airframe = airframe
        self.laws = laws
        self.config = cfg = config or ArduPilotConfig()
        self._dt = control_period_s
        mix = _command_mix(airframe)
        # factors normalised as AP_MotorsMatrix::normalise_rpy_factors (largest 0.5) and the
        # inputs scaled to match, so that factor x input is the pseudo-inverse's command
        self._throttle_per_n = float(mix[:, 0].mean())
        self._factors = np.empty((3, airframe.n_motors))
        self._input_scale = np.empty(3)
        for k in range(3):
            col = mix[:, k + 1]
            s = 0.5 / float(np.abs(col).max())
            self._factors[k] = col * s
            self._input_scale[k] = 1.0 / s
        self._hover_throttle = self._throttle_per_n * float(hover_wrench(airframe)[0])
        self._mass_kg, self._g = airframe.body.mass_kg, airframe.body.gravity_m_s2
        self.throttle_i = 0.0                # the vertical acceleration loop's integrator (throttle)
        self.rate_i = [0.0, 0.0]             # the roll and pitch rate integrators (mixer inputs)
        self.vel_up_m_s: float | None = None  # the last vertical speed the loop saw (m/s, up)
        self._thrust_demand_n = 0.0          # v[0] of the last call
        self._target_dv_m_s = 0.0            # target acceleration integrated since that speed (m/s)
        self._yaw_headroom = cfg.mot_yaw_headroom * 0.001
        self.thrust_boost = False
        self.boost_ratio = 0.0
        self.thrust_balanced = True
        self.motor_lost = 0                  # 0-based _motor_lost_index
        self.outputs = np.zeros(airframe.n_motors)  # _thrust_rpyt_out of the last call, before the limits
        self.throttle_upper = False          # limit.throttle_upper of the last call
        self.throttle_lower = False          # limit.throttle_lower of the last call
        self.throttle_in = 0.0               # get_throttle_in(): the throttle asked for, before the mixer
        self.throttle_out = 0.0              # throttle_thrust_best_plus_adj of the last call
        self._hover = np.clip(self.allocate(hover_wrench(airframe), {}), 0.0, 1.0)

    def _boost(self, boost_value: float, normal_value: float) -> float:
        """``AP_MotorsMatrix::boost_ratio``."""
        return self.boost_ratio * boost_value + (1.0 - self.boost_ratio) * normal_value

    def plan(self, failed: tuple[int, ...], status: TableStatus) -> Plan:
        return Plan(ControlMode.FULL, switches=False, reason="the matrix mixer never changes; thrust boost "
                    "leaves the lost motor out of its limits")

    def configure(self, t_s: float, recon: Reconfiguration, stuck_rad_s: Mapping[int, float],
                  events: list[Event]) -> ControlMode:
        return ControlMode.FULL

    def observe_rpm(self, omega_rad_s: FloatArray) -> Mapping[int, float]:
        return {}

    def fallback(self, failed: tuple[int, ...]) -> FloatArray:
        return self._hover

    def hover_commands(self) -> FloatArray:
        return self._hover.copy()

    def accel_loop(self, dt_s: float, cos_tilt: float, vel_down_m_s: float | None, motors_on: bool) -> None:
        """The integrator of ArduPilot's vertical acceleration loop, one period of ``dt_s``.

        ``AC_PosControl::update_z_controller`` closes the throttle on the measured vertical
        acceleration: ``throttle = hover + PID(target - measured)`` (``PSC_ACCZ_P`` 0.5,
        ``_I`` 1.0, ``_IMAX`` 800, in 0.001 throttle per cm/s^2), so a thrust the model
        does not know of (a failed motor the mixer still commands) is made up by the
        integrator, up to the motors' limit. octo-ftc's controller gives the thrust its
        model needs for its target acceleration, capped at ``max_vertical_accel_m_s2``;
        that thrust stands in for the hover throttle and the P term (0.041 against 0.05
        throttle per m/s^2) and this adds the I term. The target is the last demand's
        vertical acceleration (``thrust cos(tilt) / m - g``); the error's integral is that
        target integrated minus the change of the measured vertical speed between two
        position samples (``vel_down_m_s``, ``None`` between them), so no speed is
        differentiated. At a throttle limit the integrator may only shrink (``AC_PID``).
        """
        if not motors_on:
            self.throttle_i, self.vel_up_m_s, self._target_dv_m_s = 0.0, None, 0.0
            self.rate_i = [0.0, 0.0]
            return
        self._target_dv_m_s += (self._thrust_demand_n * cos_tilt / self._mass_kg - self._g) * dt_s
        if vel_down_m_s is None:
            return
        vel_up = -vel_down_m_s
        if self.vel_up_m_s is not None:
            # x 100 cm/s^2 per m/s^2, x 0.001 throttle per unit of the PID's output
            inc = self.config.accel_z_i * 0.1 * (self._target_dv_m_s - (vel_up - self.vel_up_m_s))
            limited = self.throttle_upper or self.throttle_lower
            if not limited or inc * self.throttle_i < 0.0:
                imax = self.config.accel_z_imax * 0.001
                self.throttle_i = min(max(self.throttle_i + inc, -imax), imax)
        self.vel_up_m_s, self._target_dv_m_s = vel_up, 0.0

    def _rate_loop(self, roll: float, pitch: float) -> tuple[float, float]:
        """The roll and pitch inputs scaled by ``attitude_gain`` plus the rate integrators:
        each grows by the input / ``rate_i_time_s`` per second, bounded by ``rate_imax``
        (``AC_AttitudeControl`` closes a rate PID whose I makes up a persistent deficit; the
        stand-in's tilt loop is octo-ftc's PD, so a moment the unchanged mixer fails to give
        is otherwise made up only by the slow position loop)."""
        cfg = self.config
        roll, pitch = roll * cfg.attitude_gain, pitch * cfg.attitude_gain
        if cfg.rate_i_time_s <= 0.0:
            return roll, pitch
        k, imax = self._dt / cfg.rate_i_time_s, cfg.rate_imax
        self.rate_i = [min(max(i + x * k, -imax), imax) for i, x in zip(self.rate_i, (roll, pitch))]
        return roll + self.rate_i[0], pitch + self.rate_i[1]

    def allocate(self, v: FloatArray, stuck_rad_s: Mapping[int, float]) -> FloatArray:
        """``output_armed_stabilizing`` for the wrench ``v``; the commands clipped to [0, 1].

        The throttle is the thrust's plus the acceleration loop's integrator (:meth:`accel_loop`)."""
        step = self._dt / self.config.boost_ramp_s
        if self.thrust_boost and not self.thrust_balanced:
            self.boost_ratio = min(1.0, self.boost_ratio + step)
        else:
            self.boost_ratio = max(0.0, self.boost_ratio - step)
        roll, pitch, yaw = (float(v[k + 1]) * self._input_scale[k] for k in range(3))
        roll, pitch = self._rate_loop(roll, pitch)
        rf, pf, yf = self._factors
        self._thrust_demand_n = float(v[0])
        throttle = min(max(float(v[0]) * self._throttle_per_n + self.throttle_i, 0.0), 1.0)
        self.throttle_in = throttle
        self.throttle_lower = throttle <= 0.0
        upper = throttle >= 1.0
        mix = self.config.thr_mix_max
        # AC_AttitudeControl_Multi::get_throttle_avg_max: towards hover for attitude authority
        avg_max = min(max(throttle, throttle * (1.0 - mix) + self._hover_throttle * mix), 1.0)
        best_rpy = min(0.5, avg_max)
        out = roll * rf + pitch * pf
        boost, lost = self.thrust_boost, self.motor_lost
        yaw_allowed = 1.0
        for i in range(len(out)):
            if yf[i] != 0.0 and (not boost or i != lost):
                yaw_allowed = min(yaw_allowed, self._yaw_room(best_rpy + out[i], yaw * yf[i]) / abs(yf[i]))
        yaw_allowed = max(yaw_allowed, self._boost(0.5, self._yaw_headroom))
        if boost and yf[lost] != 0.0:
            lost_allowed = self._yaw_room(best_rpy + out[lost], yaw * yf[lost]) / abs(yf[lost])
            yaw_allowed = self._boost(yaw_allowed, min(yaw_allowed, lost_allowed))
        yaw = min(max(yaw, -yaw_allowed), yaw_allowed)
        out = out + yaw * yf
        rpy_low = min(1.0, float(out.min()))
        others = np.delete(out, lost) if boost else out
        rpy_high = max(-1.0, float(others.max()))
        if boost and out[lost] > rpy_high:
            rpy_high = self._boost(rpy_high, float(out[lost]))
        rpy_scale = 1.0
        if rpy_high - rpy_low > 1.0:
            rpy_scale = 1.0 / (rpy_high - rpy_low)
        if avg_max + rpy_low < 0.0:
            rpy_scale = min(rpy_scale, -avg_max / rpy_low)
        rpy_high *= rpy_scale
        rpy_low *= rpy_scale
        best_rpy = -rpy_low
        thr_adj = throttle - best_rpy
        if rpy_scale < 1.0:
            upper = upper or thr_adj > 0.0
            thr_adj = 0.0
        elif thr_adj < 0.0:
            thr_adj = 0.0
        elif thr_adj > 1.0 - (best_rpy + rpy_high):
            thr_adj = 1.0 - (best_rpy + rpy_high)
            upper = True
        self.throttle_out = best_rpy + thr_adj
        self.outputs = self.throttle_out + rpy_scale * out
        self.throttle_upper = upper
        clipped: FloatArray = np.clip(self.outputs, 0.0, 1.0)
        return clipped

    @staticmethod
    def _yaw_room(thrust_rp: float, yaw_times_factor: float) -> float:
        """Room (>= 0) of one motor towards the limit the yaw request pushes it to."""
        return max(1.0 - thrust_rp if yaw_times_factor > 0.0 else thrust_rp, 0.0)
