"""The control core: it sequences the parts of one control period, and does nothing else.

The daemon (over MAVLink) and ``ftc simulate`` (in process) drive it the same way,
once per control period::

    core = FlightCore(airframe, table, CoreConfig(), FlightPlan(takeoff_s=15, altitude_m=1, land_s=68))
    core.on_attitude(AttitudeSample(...)); core.on_position(...); core.on_esc(...)
    out = core.step(t_s)        # right after the ATTITUDE sample of that period
    out.controls                # np.ndarray(n): normalised thrusts in [0, 1], motor 1..n

The parts (:class:`ftc_service.control.parts.CoreParts`) are passed in; by default
:func:`ftc_service.control.parts.build_parts` builds octo-ftc's own (detector ``octo``)::

    core = FlightCore(airframe, table, config, plan, parts=build_parts("px4", airframe, table, config))

The core is pure and deterministic: it never reads a clock; ``t_s`` and the sample
times are vehicle time. Per step it (1) advances the actuator model over the last
interval with the command it sent, (2) advances the flight plan's phase, (3) hands the
period's telemetry and the applied wrench to the detector
(:class:`ftc_service.control.detectors.base.Detector`), (4) turns its verdicts into events and lets
the supervisor grow the failed set, (5) applies a reconfiguration (allocation, actuator
model, detector, controller mode) at once, and (6) computes the wrench and allocates
it with the allocation strategy now in force
(:class:`ftc_service.control.allocation.AllocationStrategy`), so no command of the old mixer
is sent after a switch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel, Field, create_model

from mixers.airframe import Airframe
from mixers.allocators import Allocator
from mixers.bank import LawBank
from mixers.table import MixerTable, default_table
from ftc_service.control.allocation import AllocationStrategy, Reconfiguration
from ftc_service.control.controller import FlightController, FlightPlan, spin_targets
from ftc_service.control.detectors import registry
from ftc_service.control.detectors.base import Detector, DetectorInput, Verdict, VerdictKind
from ftc_service.control.events import Event
from ftc_service.control.guidance import Vec3
from ftc_service.control.isolation import RPM_TO_RAD_S, EscConfig
from ftc_service.control.loss_fit import excite_commands
from ftc_service.control.modes import ControlMode, FlightMode, FlightPhase, control_mode_of
from ftc_service.control.parachute import (EmergencyResponse, ParachuteConfig, emergency_response, lost_control,
                                           further_failure_uncontrollable)
from ftc_service.control.parts import CoreParts, build_parts
from ftc_service.control.settings import CoreSettings
from ftc_service.control.supervisor import Supervisor
from ftc_service.control.telemetry import AttitudeSample, EscSample, LatestSamples, PositionSample

__all__ = ["CoreConfig", "CoreOutput", "FlightCore", "FlightPlan", "MODES"]

#: An ESC sample is judged only within these bounds of the step's time (s).
ESC_MAX_AGE_S = 0.25
ESC_STAMP_SLACK_S = 1e-3
# an ESC sample at most this old (vehicle s) gives the motor-lag model its speeds on a re-baseline
REBASELINE_ESC_AGE_S = 0.05
#: After a re-baseline where the rotors did not hold the command, and after a restart
#: (:class:`_RpmSettle`), the motor-lag model takes the measured speeds of every fresh ESC
#: sample for this long (s) plus ``REBASELINE_RPM_TRACK_TIME_CONSTANTS`` motor time constants: the first
#: command reaches the vehicle a few periods after the step, and its rotors settle on it.
REBASELINE_COMMAND_LATENCY_S = 0.1
REBASELINE_RPM_TRACK_TIME_CONSTANTS = 5.0

#: The modes the core reports (:class:`ftc_service.control.modes.FlightMode`).
MODES = tuple(m.value for m in FlightMode)
_MODE_OF_PHASE = {p.value: FlightMode(p.value) for p in FlightPhase}
_EVENT_OF = {VerdictKind.DETECTED: "fault_detected", VerdictKind.CLEARED: "detection_cleared",
             VerdictKind.REJECTED: "isolation_rejected", VerdictKind.EXCITE: "excitation",
             VerdictKind.LAND: "land_requested"}
_MOTORS_OFF_MODES = frozenset((FlightMode.GROUND, FlightMode.LANDED, FlightMode.PARACHUTE))


def _core_config() -> type[CoreSettings]:
    """:class:`CoreConfig`: the shared fields, then each detector's own section
    (:attr:`ftc_service.control.detectors.registry.DetectorEntry.settings`: ``px4``,
    ``ardupilot``), then the parachute's."""
    fields: dict[str, Any] = {s.key: (s.model, Field(s.model(), description=s.doc))
                              for s in (e.settings for e in registry.entries()) if s is not None}
    fields["parachute"] = (ParachuteConfig, Field(ParachuteConfig(), description="the parachute the core may release"))
    return create_model("CoreConfig", __base__=CoreSettings, __module__=__name__,
                        __doc__="Every tunable of the core, with documented defaults (docs/core.md).", **fields)


if TYPE_CHECKING:
    class CoreConfig(CoreSettings):
        """Every tunable of the core, with documented defaults (docs/core.md)."""

        parachute: ParachuteConfig = ParachuteConfig()
else:
    CoreConfig = _core_config()


@dataclass(slots=True)
class CoreOutput:
    """What one :meth:`FlightCore.step` produced."""

    t_s: float
    controls: np.ndarray                 # (n,) normalised thrust commands in [0, 1]
    events: list[Event]                  # events of this step, in order
    mode: FlightMode                     # one of MODES
    residuals: np.ndarray                # (6,) the detector's residuals (octo: r1..r6 of (13)); zeros if none
    failed: tuple[int, ...] = ()         # known failed motors after this step
    control_mode: ControlMode = ControlMode.FULL
    wrench: np.ndarray = field(default_factory=lambda: np.zeros(4))  # requested v (N, N m)
    parachute_release: bool = False      # release the parachute now (the motors are cut)


# Over 15 fields and 300 lines: the parts it sequences (kept as the attributes the daemon, the
# journal and the tests read), the latest samples, the state linking one period to the next (the
# last step's time and commands, the integrators kept across a switch, the release request) and
# the journal's flight state; each period's work is its parts'.
class FlightCore:
    """The sequencer of the module docstring.

    Parameters
    ----------
    airframe
        The vehicle (``mixers.airframe.load_airframe``).
    table
        Its offline mixer table (``mixers.table.default_table(airframe)`` if ``None``).
    config
        :class:`CoreConfig`; defaults if ``None``.
    plan
        :class:`FlightPlan` (take-off, altitude, landing); defaults if ``None``.
    laws
        The prebuilt allocators of every fault set (:class:`mixers.bank.LawBank`);
        default: :func:`mixers.bank.law_bank` of ``table`` and ``config.allocator``,
        built once per process (ValueError if given for another table or kind). Every
        switch takes its allocator from here, so a reconfiguration builds, solves and
        imports nothing. Used only when ``parts`` is ``None``.
    parts
        The actuator model, detector, allocation strategy and supervisor
        (:func:`ftc_service.control.parts.build_parts`); default: the ``octo`` parts.
    controller
        The flight controller; default: one of ``config.controller`` and ``plan``.
    """

    def __init__(self, airframe: Airframe, table: MixerTable | None = None,
                 config: CoreConfig | None = None, plan: FlightPlan | None = None,
                 laws: LawBank | None = None, *, parts: CoreParts | None = None,
                 controller: FlightController | None = None) -> None:
        self.airframe = airframe
        self.table = table if table is not None else default_table(airframe)
        self.config = cfg = config or CoreConfig()
        if parts is None:
            parts = build_parts("octo", airframe, self.table, cfg, laws=laws)
        self.parts = parts
        self.laws = parts.laws
        self.actuators = parts.actuators
        self.detector: Detector = parts.detector
        self.allocation: AllocationStrategy = parts.allocation
        self.supervisor: Supervisor = parts.supervisor
        self.plan: FlightPlan | None = plan or (controller.plan if controller is not None else FlightPlan())
        self.controller = controller or FlightController(airframe, cfg.controller, self.plan)
        self.control_mode = ControlMode.FULL
        self.mode = FlightMode.GROUND
        self._samples = LatestSamples()
        self._t_prev: float | None = None
        self._controls = np.zeros(self.airframe.n_motors)
        self._snapshot: tuple[float, float, float] | None = None
        # the spinning equilibria of the equilibrium_only sets, found at start (mixers.spin)
        self._spins = spin_targets(airframe, self.table) if cfg.controller.spin_descent else {}
        # the spin sets one more failed rotor could make uncontrollable (parachute.py's foresight)
        self._fragile = {f for f in self._spins if further_failure_uncontrollable(
            f, airframe.n_motors, self.supervisor.status_of, self._spins)}
        self._release = False                 # a parachute release was requested this step
        self._rpm_settle = _RpmSettle(airframe, cfg.esc)  # the rotors after a gap (rebaseline)

    # ----- inputs ------------------------------------------------------------------
    def on_attitude(self, sample: AttitudeSample) -> None:
        self._samples.att = sample

    def on_position(self, sample: PositionSample) -> None:
        self._samples.set_position(sample)

    def on_esc(self, sample: EscSample) -> None:
        self._samples.esc = sample

    @property
    def failed(self) -> tuple[int, ...]:
        """Known failed motors (1-based, sorted)."""
        return self.supervisor.failed

    @property
    def allocator(self) -> Allocator | None:
        """The prebuilt law the allocation strategy flies with now (``None`` if it has none)."""
        return self.allocation.law

    def fallback_controls(self) -> np.ndarray:
        """Best-effort hover commands (n,) for the current failed set, prebuilt at start.

        The safe output when a step cannot be computed: thrust first, then roll and
        pitch, then yaw, for the hover wrench (``LawBank.hover_commands``). A lookup,
        no solve; read-only. Stuck rotors are treated as failed (commanded 0).
        """
        return self.allocation.fallback(self.failed)

    def rebaseline(self, t_s: float) -> None:
        """The last samples and the commands sent meanwhile do not belong together in time.

        Call after the new ATTITUDE sample, before ``step``, when the loop had a gap: its
        own stall (the backlog was dropped), a telemetry gap, a burst of queued messages.
        The vehicle held the last command through the gap, so the jump between the old
        state and the new samples is no evidence of a fault. The detector starts afresh
        instead of judging it (octo: the observer and the yaw reference restart from the
        latest measurements, the isolation and ESC evidence windows are cleared, a
        pending detection is forgotten), the next step integrates one nominal period,
        and the motor-lag model restarts from the measured rotor speeds (a fresh ESC
        sample) or else from the steady speed of the command in force. Failed set,
        mixer, hold-off and flight phase are kept.

        The rotors may not be where the held command put them: the vehicle's ESC failsafe
        may have cut them during the gap, and they spin up again only when a command
        arrives, a few periods after this one. The first fresh ESC sample tells
        (:class:`_RpmSettle`): if the rotors did not hold the command, the model takes
        the speeds of every fresh ESC sample while they settle (the ESC channel sees no
        deviation meanwhile), then runs free from the last of them; if they held it, a
        rotor that fails right after the gap is judged at once, as before.
        """
        self._t_prev = None
        self.detector.rebaseline(self._samples.att)
        act = self.actuators
        esc = self._samples.esc
        held = act.commanded_speed(self._controls)
        if esc is not None and abs(t_s - esc.t_s) <= REBASELINE_ESC_AGE_S:
            self._set_model_speeds(np.asarray(esc.rpm, dtype=float) * RPM_TO_RAD_S)
        else:
            self._set_model_speeds(held)
        self._rpm_settle.start(held)

    def _set_model_speeds(self, omega_rad_s: np.ndarray) -> None:
        """The motor-lag model's speeds (rad/s), the stuck rotors' at their stuck speed."""
        act = self.actuators
        act.omega_rad_s = np.array(omega_rad_s, dtype=float)
        for m, w in act.stuck.items():
            act.omega_rad_s[m - 1] = w

    def resume(self, t_s: float) -> None:
        """Telemetry stopped and came back; call after the new ATTITUDE sample, before ``step``.

        :meth:`rebaseline`, and the detector holds new detections off (octo: for
        ``isolation.holdoff_s``; the vehicle's own failsafe may have acted during a long
        gap). The known failed set, the mixer and the flight phase stay as they were.
        """
        self.rebaseline(t_s)
        self.detector.hold_off(t_s)

    # ----- flight state (the daemon's journal) --------------------------------------
    @property
    def position(self) -> PositionSample | None:
        """The latest position sample given, or None."""
        return self._samples.pos

    def flight_key(self) -> tuple:
        """What the journal must record when it changes (cheap: once per step)."""
        ctrl = self.controller
        return (self.supervisor.failed, self.control_mode, ctrl.phase, ctrl.origin_ned_m,
                tuple(sorted(self.supervisor.stuck)), ctrl.plan_progress)

    def flight_state(self) -> dict:
        """The flight state a restarted daemon needs to fly on (plain JSON values).

        Failed set and stuck rotor speeds (rad/s), control mode, mode, flight phase, the
        take-off point (home, NED m), heading and altitude references and the phase
        timing of the controller, its integrators, and the flight plan.
        """
        ctrl = self.controller
        return {
            "airframe": self.airframe.name,
            "failed": list(self.supervisor.failed),
            "stuck_rad_s": {str(m): float(w) for m, w in sorted(self.actuators.stuck.items())},
            "control_mode": self.control_mode.value, "mode": self.mode.value, **ctrl.phase_state(),
            "plan": self.plan.model_dump(mode="json") if self.plan is not None else None,
            "guidance": ctrl.guidance_state(),
        }

    def restore_failed(self, state: dict, t_s: float) -> None:
        """Know a journal's failed set and stuck rotors again, with their mixer and control
        mode (a restarted daemon: in flight, and on the ground, so that a second take-off
        does not forget a dead rotor). The flight phase is left as it is."""
        failed = tuple(sorted(int(m) for m in state["failed"]))
        stuck = {int(m): float(w) for m, w in state["stuck_rad_s"].items()}
        sup = self.supervisor
        if failed:
            sup.restore(failed, stuck)
            # the mode follows the table, as at the isolation; an emergency stays one
            status = sup.status_of(failed)
            mode = (ControlMode.EMERGENCY if state["control_mode"] == ControlMode.EMERGENCY
                    else control_mode_of(status))
            try:
                self._reconfigure(t_s, Reconfiguration(failed, status, mode, stuck), [])
            except Exception:
                sup.restore((), {})  # as fresh as before
                raise
        self.detector.restore(failed, stuck)

    def restore_flight(self, state: dict, t_s: float) -> None:
        """Fly on from a journal's :meth:`flight_state` (a restarted daemon, vehicle airborne).

        Call after the first ATTITUDE and position samples, before ``step``: the failed
        set's mixer and control mode, the stuck rotors' thrust, the flight phase with its
        take-off point and references come back (no new take-off); then
        :meth:`resume` (the detector starts from the measurements and holds off), and the
        motor-lag model follows the ESC samples while the rotors settle on the new
        process's commands (:class:`_RpmSettle`).
        """
        self.restore_failed(state, t_s)
        ctrl = self.controller
        ctrl.restore_phase(state)
        pos = self._samples.pos
        if ctrl.phase == FlightPhase.TAKEOFF and pos is not None and self.plan is not None:
            # the climb goes on from where the vehicle is, not from the last refresh
            ctrl.resume_climb(t_s, min(self.plan.altitude_m, max(0.0, ctrl.altitude_of(pos.pos_ned_m))))
        ctrl.restore_guidance(state.get("guidance"), t_s)
        self.mode = FlightMode(state["mode"])
        # the command the vehicle holds is unknown: the hover split of the mixer in force
        self._controls = self.allocation.hover_commands()
        self.resume(t_s)
        # a new process's first commands reach the vehicle late (it hands the seat over:
        # 20 ms measured), and they jump from the command the old one left: a rotor lags
        # the model by as much, whatever the rotors did in the gap
        self._rpm_settle.follow(t_s)

    # ----- one control period ---------------------------------------------------------
    def step(self, t_s: float) -> CoreOutput:
        """Run one control period at vehicle time ``t_s``; see the module docstring."""
        events: list[Event] = []
        samples = self._samples
        att = samples.att
        if att is None:
            return CoreOutput(t_s, np.zeros(self.airframe.n_motors), events, self.mode, self.detector.residuals.copy(),
                              self.failed, self.control_mode)
        dt = self._period(t_s)
        act = self.actuators
        controls_held = self._controls
        wrench = act.advance(dt, controls_held)
        ctrl = self.controller
        pos_m, vel = samples.position_floats()
        ctrl.update_phase(t_s, pos_m, vel, att.yaw_rad)
        motors_on = ctrl.motors_on
        height = ctrl.altitude_of(pos_m) if pos_m is not None and motors_on else None
        self._check_spin_limit(t_s, att, height, events)
        esc = self._period_esc(t_s)
        verdicts = self.detector.step(DetectorInput(
            t_s, dt, att, esc, height, motors_on, controls_held, wrench, act.omega_rad_s, act.omega_r,
            self.supervisor.failed, samples.fresh_vel_down()))
        recon = self._judge(t_s, verdicts, events) if verdicts else None
        if events:
            self._keep_integrators(recon, events)
        if recon is not None:
            self._reconfigure(t_s, recon, events)
        self._check_control_lost(t_s, att, pos_m, events)
        v_arr, controls = self._commands(t_s, dt, att, pos_m, vel)
        self._controls = controls
        self._update_mode(t_s, events)
        release, self._release = self._release, False
        return CoreOutput(t_s, controls, events, self.mode, self.detector.residuals.copy(), self.failed,
                          self.control_mode, v_arr, release)

    def _period(self, t_s: float) -> float:
        """The interval (s) since the last step: the nominal period for the first step and
        for a time that did not advance."""
        cfg = self.config
        dt = cfg.control_period_s if self._t_prev is None else t_s - self._t_prev
        if dt <= 0.0:
            dt = cfg.control_period_s
        self._t_prev = t_s
        return dt

    def _check_spin_limit(self, t_s: float, att: AttitudeSample, height: float | None, events: list[Event]) -> None:
        """In yaw_sacrificed control, a yaw rate beyond ``max_spin_rate_rad_s`` starts an emergency landing."""
        ctrl, cfg = self.controller, self.config
        if (self.control_mode is ControlMode.YAW_SACRIFICED and height is not None
                and ctrl.phase in (FlightPhase.TAKEOFF, FlightPhase.HOVER)
                and abs(att.r_rad_s) > cfg.controller.max_spin_rate_rad_s):
            # the remaining rotors cannot stop the spin-up: land while the vehicle is controllable
            ctrl.start_landing(t_s, height, cfg.controller.emergency_descent_rate_m_s)
            events.append(Event(t_s, "spin_limit", failed=self.failed,
                                extra={"r_rad_s": round(att.r_rad_s, 3),
                                       "limit_rad_s": cfg.controller.max_spin_rate_rad_s}))

    def _check_control_lost(self, t_s: float, att: AttitudeSample, pos_m: Vec3 | None, events: list[Event]) -> None:
        """With a parachute fitted, a tilt past ``parachute.loss_of_control_tilt_deg`` in flight at
        least ``parachute.min_altitude_m`` up releases it (parachute.py :func:`lost_control`)."""
        ctrl, chute = self.controller, self.config.parachute
        if not chute.enabled or not ctrl.motors_on or pos_m is None:
            return
        tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(att.roll_rad) * math.cos(att.pitch_rad)))))
        alt = ctrl.altitude_of(pos_m)
        if lost_control(tilt_deg, alt, chute):
            self._release_parachute(t_s, str(self.supervisor.status_of(self.failed)), alt, events,
                                    reason="tilt", tilt_deg=round(tilt_deg, 1))

    def _release_parachute(self, t_s: float, status: str, alt: float, events: list[Event], **extra: Any) -> None:
        """Cut the motors and ask for the release this step (event ``parachute_release``)."""
        self.controller.cut_motors(t_s)
        self._release = True
        events.append(Event(t_s, "parachute_release", failed=self.failed,
                            extra={"status": status, "altitude_m": round(alt, 2), **extra}))

    def _period_esc(self, t_s: float) -> EscSample | None:
        """The ESC sample the detector judges this period (:meth:`_fresh_esc`), or None."""
        esc = self._samples.unjudged_esc()
        return self._fresh_esc(t_s, esc) if esc is not None else None

    def _keep_integrators(self, recon: Reconfiguration | None, events: list[Event]) -> None:
        """At a detection the controller's integrators are kept, to be restored at the switch
        (:meth:`_reconfigure`); a detection cleared or rejected forgets them."""
        if self._snapshot is None and any(e.kind == "fault_detected" for e in events):
            self._snapshot = self.controller.snapshot()
        if recon is None and any(e.kind in ("detection_cleared", "isolation_rejected") for e in events):
            self._snapshot = None

    def _commands(self, t_s: float, dt: float, att: AttitudeSample, pos_m: Vec3 | None,
                  vel: Vec3 | None) -> tuple[np.ndarray, np.ndarray]:
        """The wrench asked for (4,) and the motor commands (n,) of this period, with the
        detector's excitation added; zeros with the motors off."""
        ctrl, act = self.controller, self.actuators
        if not ctrl.motors_on:
            return np.zeros(4), np.zeros(self.airframe.n_motors)
        v = ctrl.compute(dt, att.roll_rad, att.pitch_rad, att.yaw_rad, att.p_rad_s, att.q_rad_s,
                         att.r_rad_s, pos_m, vel, self.control_mode, act.omega_r)
        v_arr = np.array(v)
        controls = self.allocation.allocate(v_arr, act.stuck)
        exc = self.detector.excitation(t_s)
        if exc is not None:
            controls = excite_commands(controls, exc[0], exc[1], self.airframe.max_thrust_n)
        return v_arr, controls

    def _fresh_esc(self, t_s: float, esc: EscSample) -> EscSample | None:
        """``esc`` (newer than the last one used) if it is of this period, with the actuator
        model told its speeds; else None.

        Evidence comes only from an rpm sample of this period: one stamped after t_s
        (beyond time_boot_ms's 1 ms resolution) waits, an old one is not compared with
        the model's speeds now; so future-stamped samples cannot make the real ones look old.
        """
        if not t_s - ESC_MAX_AGE_S <= esc.t_s <= t_s + ESC_STAMP_SLACK_S:
            return None
        self._samples.esc_t_done = esc.t_s
        w_meas = np.asarray(esc.rpm, dtype=float) * RPM_TO_RAD_S
        act = self.actuators
        act.observe_speeds(w_meas)
        for m, w in self.allocation.observe_rpm(w_meas).items():
            act.set_stuck_speed(m, w)
        if self._rpm_settle.tracks(t_s, w_meas, self.supervisor.failed, act.stuck):  # after a gap (rebaseline)
            self._set_model_speeds(w_meas)
        return esc

    def _judge(self, t_s: float, verdicts: list[Verdict], events: list[Event]) -> Reconfiguration | None:
        """The detector's verdicts as events, in order; isolations go to the supervisor."""
        sup = self.supervisor
        recon = None
        for v in verdicts:
            source = v.channel.value
            if v.kind == VerdictKind.ISOLATED:
                recon = sup.isolate(t_s, v.motors, source, events, v.extra, v.stuck) or recon
            elif v.kind == VerdictKind.DEGRADED:
                self._degrade(t_s, v, events)
            else:
                motor = v.motors[0] if len(v.motors) == 1 else None
                extra = {**v.extra, "motors": list(v.motors)} if v.kind == VerdictKind.EXCITE else v.extra
                events.append(Event(t_s, _EVENT_OF[v.kind], motor=motor, failed=sup.failed, source=source,
                                    extra=extra))
                if v.kind == VerdictKind.LAND:
                    self._land_without_switching(t_s)
        return recon

    def _degrade(self, t_s: float, v: Verdict, events: list[Event]) -> None:
        """A partial loss: the rotor keeps running, the actuator model and the allocation use its
        estimated effectiveness (the allocation divides its command by it), the detector starts
        again from the new model; or (``stuck_speed_rad_s``) a stuck rotor's speed estimated
        anew. The failed set does not change: the event is ``fault_compensated``, not an
        isolation."""
        motor = v.motors[0]
        act = self.actuators
        if "stuck_speed_rad_s" in v.extra:      # a new estimate of a stuck rotor's speed (no rpm)
            if motor not in act.stuck:
                return
            w = float(v.extra["stuck_speed_rad_s"])
            act.set_stuck_speed(motor, w)
            self.supervisor.stuck[motor] = w
        else:
            set_eff = getattr(self.allocation, "set_effectiveness", None)
            if motor in self.failed or set_eff is None:
                return
            eta = float(v.extra["effectiveness"])
            set_eff(motor, eta)
            act.set_effectiveness(motor, eta)
        events.append(Event(t_s, "fault_compensated", motor=motor, failed=self.failed, source=v.channel.value,
                            extra=v.extra))
        self.detector.reconfigured(t_s, self.failed, dict(act.stuck))
        if self._snapshot is not None:      # the integrators as before the detection: the loss is compensated now
            self.controller.restore(self._snapshot)
            self._snapshot = None

    def _land_without_switching(self, t_s: float) -> None:
        """The detector cannot single out a lost rotor (a stuck rotor without rpm): land now
        at the normal descent rate with the mixer in force."""
        ctrl = self.controller
        pos = self._samples.pos
        if ctrl.phase in (FlightPhase.TAKEOFF, FlightPhase.HOVER) and pos is not None:
            ctrl.start_landing(t_s, ctrl.altitude_of(pos.pos_ned_m), self.config.controller.descent_rate_m_s)

    def _reconfigure(self, t_s: float, recon: Reconfiguration, events: list[Event]) -> None:
        """Switch allocation, actuator model, detector and control mode to ``recon`` (bumpless)."""
        act = self.actuators
        if recon.stuck:
            act.set_failed(recon.failed, dict(recon.stuck))
        mode = self.allocation.configure(t_s, recon, act.stuck, events)
        if mode != recon.control_mode:
            recon = replace(recon, control_mode=mode)
        self.detector.reconfigured(t_s, recon.failed, recon.stuck)
        act.set_failed(recon.failed, {m: act.stuck.get(m, w) for m, w in recon.stuck.items()})
        if self._snapshot is not None:
            self.controller.restore(self._snapshot)
            self._snapshot = None
        was_emergency = self.control_mode == ControlMode.EMERGENCY
        self.control_mode = ControlMode(recon.control_mode)
        ctrl = self.controller
        pos = self._samples.pos
        if recon.control_mode == ControlMode.EMERGENCY and ctrl.motors_on and pos is not None:
            self._emergency(t_s, recon, ctrl.altitude_of(pos.pos_ned_m), was_emergency, events)

    def _emergency(self, t_s: float, recon: Reconfiguration, alt: float, was_emergency: bool,
                   events: list[Event]) -> None:
        """A set that cannot hover level: parachute, spinning descent or best-effort descent (parachute.py)."""
        ctrl, cfg = self.controller, self.config
        spin = self._spins.get(recon.failed) if alt >= cfg.controller.spin_min_altitude_m else None
        fragile, spinning = recon.failed in self._fragile, was_emergency and ctrl.spin is not None
        response = emergency_response(recon.status, spin is not None, alt, cfg.parachute,
                                      further_failure_uncontrollable=fragile, spinning=spinning)
        if spin is not None and cfg.parachute.enabled and alt >= cfg.parachute.min_altitude_m:
            events.append(Event(t_s, "parachute_decision", failed=recon.failed, extra={
                "choice": response.value, "altitude_m": round(alt, 2),
                "predicted_loss_m": cfg.parachute.spin_height_loss_m, "further_failure_uncontrollable": fragile,
                "spinning": spinning}))
        if response is EmergencyResponse.RELEASE:
            self._release_parachute(t_s, str(recon.status), alt, events)
        elif response is EmergencyResponse.SPIN and spin is not None:
            att = self._samples.att
            r = att.r_rad_s if att is not None else 0.0
            target = spin.with_sign(-1.0 if r > 0.0 else 1.0)   # keep the way it turns (r is about z down)
            ctrl.start_spin(t_s, alt, target)
            events.append(Event(t_s, "spinning_descent", failed=recon.failed,
                                extra={"spin_rate_rad_s": round(target.spin_rate_rad_s, 2),
                                       "tilt_deg": round(math.degrees(target.tilt_rad), 1)}))
        elif not was_emergency:
            ctrl.start_landing(t_s, alt, cfg.controller.emergency_descent_rate_m_s)

    def _update_mode(self, t_s: float, events: list[Event]) -> None:
        phase = self.controller.phase
        mode = _MODE_OF_PHASE.get(phase) or FlightMode(phase)   # a phase FlightMode lacks: ValueError
        cm = self.control_mode
        if cm is not ControlMode.FULL and mode not in _MOTORS_OFF_MODES:
            if cm is ControlMode.EMERGENCY:
                mode = FlightMode.EMERGENCY
            elif mode is FlightMode.HOVER:   # yaw_sacrificed control while hovering
                mode = FlightMode.YAW_SACRIFICED
        if mode is not self.mode:
            events.append(Event(t_s, "mode_changed", failed=self.failed,
                                extra={"mode": mode.value, "previous": self.mode.value,
                                       "control_mode": self.control_mode.value}))
            if mode == FlightMode.LANDED:
                events.append(Event(t_s, "landed", failed=self.failed))
            self.mode = mode


class _RpmSettle:
    """Whether the motor-lag model follows the ESC samples after a re-baseline (FlightCore.rebaseline).

    :meth:`start` at the re-baseline, with the held command's steady rotor speeds; the
    first fresh ESC sample then decides (:meth:`tracks`): rotors slower, in the median,
    than ``1 - esc.rel_tolerance`` of those speeds (the ESC channel's own "far below",
    over the rotors it checks: commanded above ``esc.min_speed_fraction`` x hover speed)
    did not hold the command (the vehicle cut them), and the model follows the measured speeds for
    ``REBASELINE_COMMAND_LATENCY_S`` plus ``REBASELINE_RPM_TRACK_TIME_CONSTANTS`` motor
    time constants; otherwise it runs on, and the ESC channel judges at once. One
    rotor off does not move the median: a fault at the gap is judged as usual.
    :meth:`follow` (a restart from the journal) follows the measured speeds for as long
    without deciding.
    """

    def __init__(self, airframe: Airframe, esc: EscConfig) -> None:
        self._min_speed_rad_s = esc.min_speed_fraction * airframe.hover_speed_rad_s
        self._held_fraction = 1.0 - esc.rel_tolerance
        self._track_s = (REBASELINE_COMMAND_LATENCY_S
                         + REBASELINE_RPM_TRACK_TIME_CONSTANTS * float(np.max(airframe.time_constants_s)))
        self._held: np.ndarray | None = None      # the held command's speeds, until the decision
        self._until_s = -math.inf

    def start(self, held_rad_s: np.ndarray) -> None:
        """A re-baseline: the command held through the gap turns the rotors at ``held_rad_s``
        (a window already open stays open: a burst while the rotors settle)."""
        self._held = np.array(held_rad_s, dtype=float)

    def follow(self, t_s: float) -> None:
        """The model follows the measured speeds from ``t_s`` on, whatever they show."""
        self._held = None
        self._until_s = t_s + self._track_s

    def tracks(self, t_s: float, measured_rad_s: np.ndarray, failed: tuple[int, ...],
               stuck: Mapping[int, float]) -> bool:
        """Whether the model takes ``measured_rad_s``, the fresh ESC sample of the step at ``t_s``."""
        held = self._held
        if held is not None:
            self._held = None
            ratios = [measured_rad_s[i] / held[i] for i in range(len(held))
                      if held[i] >= self._min_speed_rad_s and i + 1 not in failed and i + 1 not in stuck]
            if ratios and float(np.median(ratios)) < self._held_fraction:
                self._until_s = max(self._until_s, t_s + self._track_s)
        return t_s < self._until_s
