"""The ``octo`` detector: super-twisting observer, residual-sign isolation and the ESC rpm channel.

Two channels behind one :class:`~ftc_service.control.detectors.base.Detector`:

- the observer channel: the super-twisting observer of (9)-(12)
  (:class:`ftc_service.control.observer.SuperTwistingObserver`) fed with the torque the core's
  actuator model says the commands produced, its residuals judged by
  :class:`ftc_service.control.isolation.ObserverIsolator` (detection, arm from the roll and
  pitch rate signs, rotor from the yaw residual of a slow yaw-rate predictor). It runs
  only while the motors are on above ``isolation.armed_altitude_m``; after each
  reconfiguration it holds off for ``isolation.holdoff_s`` and restarts from the
  measurements (the paper's supervision unit, section IV.B.1), with its gains alpha
  boosted and decaying back (``observer.switch_alpha_boost``,
  ``switch_boost_time_constant_s``): the new model is least sure then;
- the ESC channel (:class:`ftc_service.control.isolation.EscMonitor`): measured rpm against the
  modelled speeds, ``off`` and ``stuck`` verdicts; the motors must be on.

- the loss fit (:class:`ftc_service.control.loss_fit.LossFit`): a least-squares test of
  loss hypotheses over a short window of body rates and vertical speed. It decides
  the double losses the sign table cannot (two rotors lost at once: their patterns
  coincide with another pair's or cancel, :mod:`mixers.ambiguity`), telling coinciding
  candidates apart by a short bounded excitation of a candidate rotor's command
  (:meth:`OctoDetector.excitation`, applied by the core); during the hold-off after a
  switch, when the sign table is blind, it decides a single loss as well (a second
  fault close after the first). It also checks every sign-table isolation: a rotor
  stuck above its command without rpm telemetry shows the sign pattern of a loss on the
  opposite arm, but not the size of one (``isolation.fit.stuck_scale_min``); such an
  isolation is refused and the detector asks the core to land without switching
  (:attr:`~ftc_service.control.detectors.base.VerdictKind.LAND`).

The observer channel runs while the motors are on, at least
``isolation.armed_min_height_m`` above the take-off point, and either above
``isolation.armed_altitude_m`` or with the healthy rotors' mean modelled speed at
``isolation.armed_speed_fraction`` of the hover speed or more (the rotors carry the
vehicle: early in the climb and late in the landing the observer watches too).

Observer channel states::

    monitor --detection--> detected --isolation--> (core switches) --> holding_off --> monitor
                              \\--clear / reject--> monitor

Without rpm telemetry, a cut rotor of a coaxial pair with interference may coast, and
while it spins its partner keeps the both-spinning efficiency: that partner's thrust
is unknown until the cut rotor must have stopped. The detector models the middle of
the interval on the shared actuator model, widens alpha by the uncertainty and asks
the isolator for more evidence before it names that partner.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any
from enum import StrEnum

import numpy as np
from pydantic import BaseModel

from mixers.airframe import Airframe
from ftc_service.control.detectors.base import (Channel, Detector, DetectorInput, SharedActuators, Verdict,
                                                VerdictKind)
from ftc_service.control.isolation import (EscConfig, EscMonitor, IsolationConfig, ObserverIsolator, Verdict as IsoVerdict,
                                   YawReference)
from ftc_service.control.loss_fit import FitVerdict, LossFit, LossFitConfig, StuckEvidence
from ftc_service.control.model import RotationalModel
from ftc_service.control.observer import ObserverConfig, SuperTwistingObserver
from ftc_service.control.telemetry import AttitudeSample

__all__ = ["ObserverState", "OctoDetector", "judge_stuck"]


class ObserverState(StrEnum):
    """The observer channel's state."""

    MONITOR = "monitor"
    DETECTED = "detected"
    HOLDING_OFF = "reconfigured"   # after a switch, until the hold-off ends


# the states as module constants: a member looked up on the enum class costs ~0.1 us in
# Python 3.11, and the observer channel compares its state a few times every period
_MONITOR, _DETECTED, _HOLDING_OFF = ObserverState.MONITOR, ObserverState.DETECTED, ObserverState.HOLDING_OFF


def judge_stuck(ev: StuckEvidence | None, cfg: LossFitConfig, age_s: float) -> str:
    """``"stuck"``, ``"loss"``, ``"wait"``, ``"unsure"`` or ``"none"``: another rotor stuck or
    the named one lost, from a check window's costs.

    ``"none"``: no rotor off the named one's arm could have stuck at a thrust that fits
    (none had that thrust lately), the loss stands alone. ``"stuck"``: the stuck rotor's
    cost undercuts the loss's by ``stuck_margin`` and is at most ``stuck_ratio`` of it,
    and explains most of the data, and the stuck rotor's coaxial partner leaves
    ``stuck_pair_margin`` more (else ``"unsure"``: which of the arm's two is not known,
    and naming the wrong one would leave the stuck one flown as healthy); ``"loss"``: the reverse by ``stuck_margin``; else
    ``"wait"``, ``"unsure"`` after ``stuck_wait_s``.
    """
    if ev is None or ev.stuck_motor == 0:
        return "none"
    if (ev.stuck_cost + cfg.stuck_margin <= ev.loss_cost and ev.stuck_cost <= cfg.stuck_ratio * ev.loss_cost
            and ev.stuck_cost <= (1.0 - cfg.explained_min) * ev.null_cost):
        if ev.stuck_known:
            return "stuck"
        return "stuck" if ev.pair_gap >= cfg.stuck_pair_margin and not ev.suspect else "unsure"
    if ev.loss_cost + cfg.stuck_margin <= ev.stuck_cost:
        return "loss"
    return "unsure" if age_s >= cfg.stuck_wait_s else "wait"


# 29 fields: the parts it composes (observer, isolator, ESC monitor, loss fit, yaw reference,
# the shared actuator model) and the evidence that links one period to the next (the pending
# verdict, the detection's time, hold-off, excitation and landing requests, the last rates and
# rpm); splitting them further would pass the same period state between the parts.
class OctoDetector(Detector):
    """octo-ftc's detector (module docstring).

    Parameters
    ----------
    airframe
        The vehicle.
    actuators
        The core's actuator model, as far as a detector may use it
        (:class:`~ftc_service.control.detectors.base.SharedActuators`): the detector sets
        the assumed efficiency of a cut rotor's partner on it while that partner's thrust
        is uncertain.
    observer, isolation, esc
        The observer's gains, the observer channel's thresholds, the ESC channel's.
    use_esc
        Use the ESC rpm channel.
    control_period_s
        Nominal period (the yaw residual's window).
    decidable
        Whether a failed set may come out of a pair decision of the loss fit (the core:
        the table flies it with roll and pitch control, ``controllable`` or
        ``yaw_sacrificed``); default: every set.
    yaw_free
        Whether such a set is flown without yaw control (the core: ``yaw_sacrificed``):
        the fit tells it from a pair that coincides with it but in yaw by excitation only
        (:class:`~ftc_service.control.loss_fit.LossFit`); default: none.
    """

    name = "octo"

    def __init__(self, airframe: Airframe, actuators: SharedActuators, observer: ObserverConfig | None = None,
                 isolation: IsolationConfig | None = None, esc: EscConfig | None = None, use_esc: bool = True,
                 control_period_s: float = 0.005,
                 decidable: Callable[[tuple[int, ...]], bool] | None = None,
                 yaw_free: Callable[[tuple[int, ...]], bool] | None = None) -> None:
        self.airframe = airframe
        self.actuators = actuators
        self.observer_config = ocfg = observer or ObserverConfig()
        self.config = iso = isolation or IsolationConfig()
        self.model = RotationalModel(airframe)
        self.observer = SuperTwistingObserver(self.model, ocfg.lam, ocfg.alpha)
        self.yaw_reference = YawReference(control_period_s, iso.yaw_reference_time_constant_s,
                                          iso.yaw_filter_time_constant_s, iso.yaw_window_s)
        self.isolator = ObserverIsolator(airframe, iso)
        self.esc = EscMonitor(airframe, esc) if use_esc else None
        self.state = _MONITOR
        self.residuals = np.zeros(6)
        self._holdoff_from = -math.inf    # the hold-off started here; it ends holdoff_s later (read live)
        self._detected_t: float | None = None
        self._observer_on = False
        self._att: AttitudeSample | None = None
        self._prev_rates = (0.0, 0.0, 0.0)
        self._rpm_seen = False
        self._healthy_of: tuple[int, ...] = ()
        self._healthy = [True] * airframe.n_motors
        self._t_reconf = 0.0
        self._boost_until = 0.0
        self._uncertain: dict[int, float] = {}   # motor -> until when its efficiency is unknown
        self._hover_speed = airframe.hover_speed_rad_s
        self._kfs = airframe.thrust_coefficient
        self._max_thrust_n = airframe.max_thrust_n
        self.fit = LossFit(airframe, iso.fit, control_period_s, decidable=decidable, yaw_free=yaw_free)
        self._pending: tuple[IsoVerdict, float] | None = None   # a sign-table isolation waiting for its check
        self._land_asked = False
        self._fit_singles_from = -1.0     # the fit may decide a single loss in a hold-off after a switch
        self._eta: dict[int, float] = {}  # motor -> estimated effectiveness after a partial loss (DEGRADED)
        self._recompensated: set[int] = set()   # motors whose effectiveness was raised again once

    @property
    def holding_off(self) -> bool:
        """The observer channel waits out the hold-off after a switch (or a gap)."""
        return self.state == _HOLDING_OFF

    # ----- one period --------------------------------------------------------------
    def step(self, inp: DetectorInput) -> list[Verdict]:
        att = self._att = inp.attitude
        t_s, dt = inp.t_s, inp.dt_s
        verdicts: list[Verdict] = []
        if inp.failed != self._healthy_of:
            self._healthy_of = inp.failed
            self._healthy = [m not in inp.failed for m in range(1, len(self._healthy) + 1)]
        healthy = self._healthy   # copied before an isolation of this period marks a motor
        armed = self._armed(inp, healthy)
        restart = False
        if self._boost_until > t_s:
            self._boost_alpha(t_s)
        elif self._boost_until > 0.0:
            self.observer.scale_alpha(1.0)
            self._boost_until = 0.0
        rates = (p, q, r) = (att.p_rad_s, att.q_rad_s, att.r_rad_s)
        if armed and self._observer_on:
            _, tx, ty, tz = inp.wrench.tolist()
            omega_r = inp.omega_r
            res = self.observer.update(dt, att.roll_rad, att.pitch_rad, att.yaw_rad, p, q, r, tx, ty, tz, omega_r)
            p0, q0, r0 = self._prev_rates
            accel = self.model.body_accel(p0, q0, r0, tx, ty, tz, omega_r)
            yaw_res = self.yaw_reference.update(dt, r, accel[2])
            restart = self._observer_step(t_s, dt, res, yaw_res, inp.omega_model_rad_s, healthy, verdicts)
            self.residuals[:] = res
            self._fit_step(inp, rates, accel, healthy, verdicts)
        elif armed:
            restart = True
            self._observer_on = True
        elif self._observer_on:
            self._disarm()
            self._observer_on = False
            self.residuals[:] = 0.0
            self.fit.close()
        if inp.esc is not None:
            self._rpm_seen = True
            if inp.motors_on and self.esc is not None:
                self._esc_step(inp.esc.rpm, inp.omega_model_rad_s, healthy, verdicts)
        if restart:
            self._restart(att)
        self._prev_rates = rates
        return verdicts

    def _observer_step(self, t_s: float, dt_s: float, res: list[float], yaw_res: float, omega_rad_s: np.ndarray,
                       healthy: list[bool], verdicts: list[Verdict]) -> bool:
        """Judge one observer sample; True asks for an observer restart."""
        if self.state == _HOLDING_OFF:
            if t_s < self._holdoff_from + self.config.holdoff_s:
                return False
            self.state = _MONITOR
            self.isolator.reset()
            return True
        if self._pending is not None:
            return self._check_pending(t_s, healthy, verdicts)
        v: IsoVerdict | None = self.isolator.update(t_s, dt_s, res, yaw_res, healthy, omega_rad_s)
        if v is None:
            return False
        if v.kind == "detected":
            self.state = _DETECTED
            self._detected_t = t_s
            verdicts.append(Verdict(VerdictKind.DETECTED, Channel.OBSERVER, extra=v.extra))
            return False
        if v.kind in ("cleared", "rejected"):
            self.state = _MONITOR
            kind = VerdictKind.CLEARED if v.kind == "cleared" else VerdictKind.REJECTED
            verdicts.append(Verdict(kind, Channel.OBSERVER, extra=v.extra))
            return True
        assert v.kind == "isolated" and v.motor is not None
        self._pending = (v, t_s)
        return self._check_pending(t_s, healthy, verdicts)

    def _check_pending(self, t_s: float, healthy: list[bool], verdicts: list[Verdict]) -> bool:
        """A sign-table isolation goes out once the loss fit has seen enough of it.

        First "another rotor stuck" against "the named rotor lost"
        (:meth:`~ftc_service.control.loss_fit.LossFit.stuck_evidence`, :func:`judge_stuck`):
        stuck, that rotor is isolated as stuck at the fitted thrust (the named one, its
        diagonal, never); undecided after ``fit.stuck_wait_s``, refused, and the core is
        asked, once, to land without switching. Then the size of the loss: a whole loss is
        isolated; less than ``fit.partial_scale_max`` of one is a partial loss
        (:meth:`_partial`). A scale between that and ``stuck_scale_accept`` waits for
        ``stuck_check_final_samples`` (a cut rotor that coasts loses its thrust
        gradually). Nothing to judge within ``fit.check_wait_s``: isolated as before.
        """
        assert self._pending is not None
        v, t_first = self._pending
        assert v.motor is not None
        cfg = self.config.fit
        scale = self.fit.loss_scale(v.motor) if cfg.enabled else 1.0
        waited = t_s - t_first >= cfg.check_wait_s
        if scale is None and not waited:
            return False
        own = scale is not None and scale >= cfg.partial_scale_max and v.motor in self.fit.suspects
        ev = self.fit.stuck_evidence(v.motor, self._land_asked, own) if cfg.enabled and scale is not None else None
        judged = judge_stuck(ev, cfg, t_s - t_first)
        if judged == "wait":
            return False
        extra = dict(v.extra)
        if scale is not None:
            extra["loss_scale"] = round(scale, 3)
        if ev is not None and judged in ("stuck", "unsure") and not self._land_asked:
            again = self._recompensate(v.motor, ev, extra, verdicts)
            if again:
                self.hold_off(t_s)
                return True
        if judged == "stuck" and self._land_asked and ev is not None and not ev.stuck_known:
            judged = "unsure"   # landing for a stuck rotor already: no more naming on weaker evidence
        if ev is not None and judged == "stuck":
            return self._stuck_isolation(t_s, v.motor, ev, extra, healthy, verdicts)
        if (scale is not None and ev is not None and judged != "unsure" and scale < cfg.partial_scale_max
                and not self._land_asked):
            if self.fit.check_samples < cfg.partial_check_samples:
                return False    # not urgent: a better estimate of the effectiveness
            return self._partial(t_s, v.motor, ev, extra, verdicts)
        if (scale is not None and scale < cfg.stuck_scale_accept and not waited
                and self.fit.check_samples < cfg.stuck_check_final_samples):
            return False        # a coasting rotor's loss grows: look a little longer
        self._pending = None
        if judged == "unsure" or (scale is not None and scale < cfg.stuck_scale_min):
            verdicts.append(Verdict(VerdictKind.REJECTED, Channel.OBSERVER, (v.motor,), extra={
                **extra, "reason": f"the residuals name motor {v.motor} but the evidence fits a rotor stuck "
                "above its command as well (no rpm to tell)"}))
            if not self._land_asked:
                self._land_asked = True
                verdicts.append(Verdict(VerdictKind.LAND, Channel.OBSERVER, (v.motor,), extra={
                    "reason": "the evidence does not single out a lost rotor: land without switching"}))
            self.hold_off(t_s)
            return True
        if self._detected_t is not None:
            extra["detected_s"] = round(self._detected_t, 6)
        verdicts.append(Verdict(VerdictKind.ISOLATED, Channel.OBSERVER, (v.motor,), extra=extra))
        healthy[v.motor - 1] = False
        self._healthy_of = (-1,)   # the cached list now holds this period's isolation: rebuild next time
        return False

    def _stuck_isolation(self, t_s: float, named: int, ev: StuckEvidence, extra: dict[str, Any],
                         healthy: list[bool], verdicts: list[Verdict]) -> bool:
        """Isolate ``ev.stuck_motor`` as stuck at the fitted thrust (its speed for the core's
        stuck-rotor allocation, as the ESC channel's ``stuck`` verdict gives it); a rotor
        known stuck already gets the new estimate of its speed instead (``DEGRADED`` with
        ``stuck_speed_rad_s``)."""
        self._pending = None
        m = ev.stuck_motor
        speed = math.sqrt(max(ev.stuck_thrust_n, 0.0) / self._kfs)
        extra = {**extra, "by": "fit-stuck", "named": named, "stuck_thrust_n": round(ev.stuck_thrust_n, 3)}
        if ev.stuck_known:      # a known stuck rotor's thrust was off: the new estimate, no isolation
            verdicts.append(Verdict(VerdictKind.DEGRADED, Channel.OBSERVER, (m,),
                                    extra={**extra, "stuck_speed_rad_s": round(speed, 2)}))
            return False
        extra["costs"] = [round(ev.loss_cost, 1), round(ev.stuck_cost, 1)]
        if self._detected_t is not None:
            extra["detected_s"] = round(self._detected_t, 6)
        verdicts.append(Verdict(VerdictKind.ISOLATED, Channel.OBSERVER, (m,), stuck={m: speed}, extra=extra))
        healthy[m - 1] = False
        self._healthy_of = (-1,)
        return False

    def _recompensate(self, named: int, ev: StuckEvidence, extra: dict[str, Any], verdicts: list[Verdict]) -> bool:
        """A rotor compensated for a partial loss gives more than its estimate: its excess has the
        pattern of a loss on the opposite arm, as a stuck rotor's. Where that rotor's own
        fit (a negative loss scale) explains the window at least as well as the named loss
        and better than that arm's rotor stuck (a rotor stuck below its command shows first
        as a partial loss, then above it as this), its effectiveness is estimated anew
        (``DEGRADED``), once per rotor, never beyond a whole rotor's thrust; True if so."""
        cfg = self.config.fit
        named_arm = {named, self.actuators.partner_of(named)}
        best: tuple[float, int, float] | None = None
        for m in self._eta:
            if m in named_arm or m in self._recompensated:
                continue
            fit = self.fit.partial_fit(m)
            stuck_arm = ev.stuck_motor in (m, self.actuators.partner_of(m))
            if (fit is not None and fit[0] < -cfg.partial_scale_min and fit[1] <= ev.loss_cost
                    and self._eta[m] * (1.0 - fit[0]) <= 1.05 and not (stuck_arm and ev.stuck_cost + cfg.stuck_margin <= fit[1])):
                if best is None or fit[1] < best[0]:
                    best = (fit[1], m, fit[0])
        if best is None:
            return False
        _, m, scale = best
        self._pending = None
        self._recompensated.add(m)
        eta = min(1.0, self._eta[m] * (1.0 - scale))
        self._eta[m] = eta
        verdicts.append(Verdict(VerdictKind.DEGRADED, Channel.OBSERVER, (m,),
                                extra={**extra, "named": named, "loss_scale": round(scale, 3), "effectiveness": round(eta, 3)}))
        return True

    def _partial(self, t_s: float, motor: int, ev: StuckEvidence, extra: dict[str, Any],
                 verdicts: list[Verdict]) -> bool:
        """A partial loss of ``motor``: its effectiveness from the fitted scale, compounded
        with what is known already (``1 - scale`` of the modelled thrust). The rotor keeps
        running; the core compensates (:attr:`VerdictKind.DEGRADED`). A fit that does not
        explain the data (``partial_explained_min``) or shows less than ``partial_scale_min`` of a
        loss names nothing: refused, no landing. Named on the coaxial partner of a rotor
        compensated already, the estimate goes to that rotor (the same roll and pitch
        deficit; the two differ in yaw only, a partial loss's smallest trace)."""
        cfg = self.config.fit
        self._pending = None
        scale = ev.loss_scale
        if scale < cfg.partial_scale_min or ev.loss_cost > (1.0 - cfg.partial_explained_min) * ev.null_cost:
            verdicts.append(Verdict(VerdictKind.REJECTED, Channel.OBSERVER, (motor,), extra={
                **extra, "reason": f"the residuals name motor {motor} but its loss does not explain them"}))
            self.hold_off(t_s)
            return True
        partner = self.actuators.partner_of(motor)
        if motor not in self._eta and partner in self._eta:
            extra = {**extra, "named": motor}
            motor = partner     # the arm's deficit again: the rotor compensated already, not a second one
        elif extra.get("forced") and partner != motor and partner not in self._eta:
            # the yaw residual did not pick the arm's rotor (its timeout did): the fit's yaw
            # channel with the pair weights picks it, or nobody does (a rotor of the arm stuck
            # below its command shows as this loss too: compensating its partner is a wrong
            # diagnosis, and leaving it is safe)
            if ev.partner_gain >= cfg.stuck_pair_margin:
                extra = {**extra, "named": motor}
                motor = partner
            elif ev.partner_gain > -cfg.stuck_pair_margin:
                verdicts.append(Verdict(VerdictKind.REJECTED, Channel.OBSERVER, (motor,), extra={
                    **extra, "reason": f"a partial loss on the arm of motor {motor}, but which of its rotors is "
                    "not known (the yaw does not tell)"}))
                self.hold_off(t_s)
                return True
        eta = max(cfg.partial_effectiveness_min, self._eta.get(motor, 1.0) * (1.0 - scale))
        self._eta[motor] = eta
        self.fit.suspects = frozenset(self._eta) | frozenset(self.actuators.partner_of(m) for m in self._eta)
        if self._detected_t is not None:
            extra["detected_s"] = round(self._detected_t, 6)
        verdicts.append(Verdict(VerdictKind.DEGRADED, Channel.OBSERVER, (motor,),
                                extra={**extra, "effectiveness": round(eta, 3)}))
        return False

    def _fit_step(self, inp: DetectorInput, rates: tuple[float, float, float], accel: tuple[float, float, float],
                  healthy: list[bool], verdicts: list[Verdict]) -> None:
        """One period of the loss fit (``rates``: the measured body rates, rad/s; ``accel``: the
        model's body acceleration, rad/s^2, from the last period's rates and this interval's
        torque); its decisions as verdicts."""
        fit = self.fit
        # a cut rotor's partner has an uncertain thrust (no rpm, interference): the model
        # the fit compares with is not good enough for any rule but the partner's (its
        # loss is far beyond that uncertainty)
        partner_only = bool(self._uncertain)
        att = inp.attitude
        kfs = self._kfs
        thrust = [kfs * (w * w) for w in inp.omega_model_rad_s.tolist()]
        for m, eta in self._eta.items():
            thrust[m - 1] *= eta
        tilt_cos = math.cos(att.roll_rad) * math.cos(att.pitch_rad)
        state = self.state
        singles = state == _HOLDING_OFF and inp.t_s >= self._fit_singles_from
        fv: FitVerdict | None = fit.update(inp.t_s, inp.dt_s, rates, accel, thrust, inp.vel_down_m_s, tilt_cos,
                                           trigger=state == _DETECTED and not partner_only, singles=singles,
                                           partner_only=partner_only)
        if fv is None:
            return
        extra = {"by": "fit", **fv.extra}
        if self._land_asked:
            return      # a rotor stuck without rpm is suspected: the fit's pair hypotheses do not hold it
        if fv.kind == "excite":
            verdicts.append(Verdict(VerdictKind.EXCITE, Channel.OBSERVER, fv.motors, extra=extra))
            return
        new = tuple(m for m in fv.motors if healthy[m - 1])
        if not new:
            return
        if self.state != _DETECTED:
            verdicts.append(Verdict(VerdictKind.DETECTED, Channel.OBSERVER, extra={"by": "fit"}))
        elif self._detected_t is not None:
            extra["detected_s"] = round(self._detected_t, 6)
        self._pending = None
        self.isolator.reset()
        verdicts.append(Verdict(VerdictKind.ISOLATED, Channel.OBSERVER, new, extra=extra))
        for m in new:
            healthy[m - 1] = False
        self._healthy_of = (-1,)

    def excitation(self, t_s: float) -> tuple[tuple[int, ...], float] | None:
        """Rotors to excite now and the extra thrust (N) for each: the core adds it to their
        commands (:func:`ftc_service.control.loss_fit.excite_commands`). ``None`` most of the time."""
        return self.fit.excitation(t_s)

    # ----- settings a ground station may change (the registry's FTC_ISO_*, FTC_ESC_*) -------
    def tunable(self, section: str) -> BaseModel | None:
        """``isolation``: the observer channel's :class:`IsolationConfig`; ``esc``: the ESC
        channel's :class:`EscConfig` (``None`` without the ESC channel)."""
        if section == "isolation":
            return self.config
        if section == "esc" and self.esc is not None:
            return self.esc.config
        return None

    def retune(self, section: str, settings: BaseModel) -> None:
        """The detector and its isolator fly on with new isolation settings; the ESC
        monitor with new ESC settings: both from the next period on (the isolator's
        thresholds, the hold-off under way, the counts and timeouts are read live)."""
        if section == "isolation" and isinstance(settings, IsolationConfig):
            self.config = self.isolator.config = settings
        elif section == "esc" and self.esc is not None and isinstance(settings, EscConfig):
            self.esc.config = settings
        else:
            super().retune(section, settings)

    def _armed(self, inp: DetectorInput, healthy: list[bool]) -> bool:
        """The observer channel runs (module docstring): motors on, off the ground, and high
        enough or carried by the rotors."""
        cfg = self.config
        h = inp.height_m
        if not inp.motors_on or h is None or h <= cfg.armed_min_height_m:
            return False
        if h > cfg.armed_altitude_m:
            return True
        speeds = [float(inp.omega_model_rad_s[i]) for i in range(len(healthy)) if healthy[i]]
        return bool(speeds) and sum(speeds) / len(speeds) >= cfg.armed_speed_fraction * self._hover_speed

    def _esc_step(self, rpm: np.ndarray, expected_rad_s: np.ndarray, healthy: list[bool],
                  verdicts: list[Verdict]) -> None:
        assert self.esc is not None
        found = self.esc.update_kinds(rpm, expected_rad_s, healthy)
        if not found:
            return
        stuck = {m: self.esc.stuck_speed_rad_s[m] for m, kind in found if kind == "stuck"}
        for m, kind in found:
            extra = {"fault": "stuck", "speed_rad_s": round(stuck[m], 2)} if kind == "stuck" else {}
            verdicts.append(Verdict(VerdictKind.DETECTED, Channel.ESC, (m,), extra=extra))
        verdicts.append(Verdict(VerdictKind.ISOLATED, Channel.ESC, tuple(m for m, _ in found), stuck=stuck))
        for m, _ in found:
            healthy[m - 1] = False
        self._healthy_of = (-1,)

    def _restart(self, att: AttitudeSample) -> None:
        """The observer and the yaw reference start again from the measurements."""
        self.observer.reset(att.roll_rad, att.pitch_rad, att.yaw_rad, att.p_rad_s, att.q_rad_s, att.r_rad_s)
        self.yaw_reference.reset(att.r_rad_s)

    def _disarm(self) -> None:
        """Forget a pending detection (the observer channel stops, e.g. near the ground)."""
        self.isolator.reset()
        self._pending = None
        if self.state == _DETECTED:
            self.state = _MONITOR
        self._detected_t = None

    def _boost_alpha(self, t_s: float) -> None:
        """Observer gains after a reconfiguration: a decaying boost plus the known uncertainty."""
        ocfg = self.observer_config
        factor = 1.0 + ocfg.switch_alpha_boost * math.exp(-(t_s - self._t_reconf) / ocfg.switch_boost_time_constant_s)
        ex = ey = 0.0
        for m, until in list(self._uncertain.items()) if self._uncertain else ():
            if t_s > until:
                del self._uncertain[m]
                self.actuators.assume_efficiency(m, None)
                self.isolator.uncertain = frozenset(self._uncertain)
                continue
            ux, uy = self.actuators.efficiency_uncertainty(m)
            ex, ey = max(ex, 1.25 * ux), max(ey, 1.25 * uy)
        self.observer.scale_alpha(factor, (ex, ey))

    # ----- told by the core ----------------------------------------------------------
    def reconfigured(self, t_s: float, failed: tuple[int, ...], stuck: Mapping[int, float]) -> None:
        """Hold off, restart, boost the gains; model a cut rotor's partner as uncertain (no rpm).

        Called before the core gives the actuator model the new failed set, so
        ``actuators.failed`` is still the set flown so far.
        """
        self.isolator.reset()
        self._pending = None
        self.state = _HOLDING_OFF
        self._holdoff_from = t_s
        self._detected_t = None
        self.fit.set_failed(failed, t_s, tuple(stuck))
        # a compensation (the same failed set) is no switch: the fit decides pairs only
        self._fit_singles_from = t_s if tuple(failed) != self.actuators.failed else t_s + self.config.holdoff_s
        act = self.actuators
        new = [m for m in failed if m not in act.failed]
        coax = self.airframe.coaxial
        if not self._rpm_seen and coax.efficiency_both != coax.efficiency_single:
            # the middle of the interval: half the error whether the cut rotor brakes or coasts
            for m in new:
                p = act.partner_of(m)
                if p not in failed:
                    self._uncertain[p] = t_s + 1.2 * act.coast_time_s(m)
                    act.assume_efficiency(p, 0.5 * (coax.efficiency_both + coax.efficiency_single))
        for m in failed:
            if self._uncertain.pop(m, None) is not None:
                act.assume_efficiency(m, None)
        self.isolator.uncertain = frozenset(self._uncertain)
        self._t_reconf = t_s
        self._boost_until = max([t_s + 5.0 * self.observer_config.switch_boost_time_constant_s,
                                 *self._uncertain.values()])
        if self._att is not None:
            self._restart(self._att)

    def rebaseline(self, attitude: AttitudeSample | None) -> None:
        if attitude is not None:
            self._att = attitude
            self._restart(attitude)
            self._prev_rates = (attitude.p_rad_s, attitude.q_rad_s, attitude.r_rad_s)
        self._disarm()
        self.fit.close()
        if self.esc is not None:
            self.esc.reset()

    def hold_off(self, t_s: float) -> None:
        self._disarm()
        self.fit.close()
        self.state = _HOLDING_OFF
        self._holdoff_from = t_s
        self._fit_singles_from = t_s + self.config.holdoff_s   # not a switch: the fit decides pairs only

    def restore(self, failed: tuple[int, ...], stuck: Mapping[int, float]) -> None:
        self.fit.set_failed(failed, stuck=tuple(stuck))
        self._uncertain.clear()
        self.isolator.uncertain = frozenset()
        for m in range(1, self.airframe.n_motors + 1):
            self.actuators.assume_efficiency(m, None)
        self._observer_on = False
