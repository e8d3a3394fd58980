"""The control core: one facade over observer, isolation, supervisor, controller, allocator.

The daemon (over MAVLink) and ``ftc simulate`` (in process) drive it the same way,
once per control period::

    core = FlightCore(airframe, table, CoreConfig(), FlightPlan(takeoff_s=15, altitude_m=1, land_s=68))
    core.on_attitude(AttitudeSample(...)); core.on_position(...); core.on_esc(...)
    out = core.step(t_s)        # right after the ATTITUDE sample of that period
    out.controls                # np.ndarray(8): normalised thrusts in [0, 1], motor 1..8

The core is pure and deterministic: it never reads a clock; ``t_s`` and the sample
times are vehicle time. Per step it (1) advances the actuator model over the last
interval with the command it sent, (2) updates the observer and the yaw reference,
(3) lets the supervisor judge the observer sample and any new ESC sample, (4)
applies a reconfiguration (mixer, observer model, controller mode) at once, and (5)
computes the wrench and allocates it with the mixer now in force, so no command of
the old mixer is sent after a switch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from mixers.airframe import N_MOTORS, Airframe
from mixers.allocators import Allocator
from mixers.bank import LawBank, law_bank
from mixers.effectiveness import effectiveness_matrix, hover_wrench
from mixers.table import MixerTable, default_table
from ftc_service.controller import ControllerConfig, FlightController, FlightPlan, spin_targets
from ftc_service.events import Event
from ftc_service.isolation import (RPM_TO_RAD_S, EscConfig, EscMonitor, IsolationConfig, ObserverIsolator,
                                   YawReference)
from ftc_service.model import ActuatorModel, RotationalModel
from ftc_service.observer import ObserverConfig, SuperTwistingObserver
from ftc_service.parachute import EmergencyResponse, ParachuteConfig, emergency_response
from ftc_service.supervisor import CONTROL_MODES, Reconfiguration, Supervisor
from ftc_service.telemetry import AttitudeSample, EscSample, PositionSample

__all__ = ["CoreConfig", "CoreOutput", "FlightCore", "FlightPlan", "MODES"]

#: An ESC sample is judged only within these bounds of the step's time (s).
ESC_MAX_AGE_S = 0.25
ESC_STAMP_SLACK_S = 1e-3
# an ESC sample at most this old (vehicle s) gives the motor-lag model its speeds on a re-baseline
REBASELINE_ESC_AGE_S = 0.05

MODES = ("ground", "takeoff", "hover", "landing", "landed", "yaw_sacrificed", "emergency", "parachute")


class CoreConfig(BaseModel):
    """Every tunable of the core, with documented defaults (docs/core.md)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    control_period_s: Annotated[float, Field(ge=1e-4, le=0.1)] = Field(
        0.005, description="nominal control period (s), 0.1 ms to 100 ms; the first step and the yaw window use it")
    allocator: Literal["table", "qp"] = Field("table", description="runtime allocator of mixers.allocators")
    use_esc: bool = Field(True, description="use ESC rpm telemetry as a second isolation channel")
    observer: ObserverConfig = ObserverConfig()
    isolation: IsolationConfig = IsolationConfig()
    esc: EscConfig = EscConfig()
    controller: ControllerConfig = ControllerConfig()
    parachute: ParachuteConfig = ParachuteConfig()


@dataclass(slots=True)
class CoreOutput:
    """What one :meth:`FlightCore.step` produced."""

    t_s: float
    controls: np.ndarray                 # (8,) normalised thrust commands in [0, 1]
    events: list[Event]                  # events of this step, in order
    mode: str                            # one of MODES
    residuals: np.ndarray                # (6,) r1..r6 of (13); zeros while the observer is off
    failed: tuple[int, ...] = ()         # known failed motors after this step
    control_mode: str = "full"           # "full" | "yaw_sacrificed" | "emergency"
    wrench: np.ndarray = field(default_factory=lambda: np.zeros(4))  # requested v (N, N m)
    parachute_release: bool = False      # release the parachute now (motors are cut)


class FlightCore:
    """The facade of the module docstring.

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
        built once per process (ValueError if given for another table or kind). Every switch takes its allocator from here, so a
        reconfiguration builds, solves and imports nothing.
    """

    def __init__(self, airframe: Airframe, table: MixerTable | None = None,
                 config: CoreConfig | None = None, plan: FlightPlan | None = None,
                 laws: LawBank | None = None) -> None:
        self.airframe = airframe
        self.table = table if table is not None else default_table(airframe)
        self.config = cfg = config or CoreConfig()
        self.laws = laws if laws is not None else law_bank(airframe, self.table, cfg.allocator)
        if self.laws.table is not self.table or self.laws.kind != cfg.allocator:
            raise ValueError(f"the prebuilt laws are of another table or allocator ({self.laws.kind!r}, "
                             f"config {cfg.allocator!r}): build them with mixers.bank.law_bank(airframe, table, "
                             "config.allocator)")
        self.plan = plan or FlightPlan()
        self.model = RotationalModel(airframe)
        self.actuators = ActuatorModel(airframe, reaction_torque=cfg.observer.rotor_reaction_torque)
        self.observer = SuperTwistingObserver(self.model, cfg.observer.lam, cfg.observer.alpha)
        iso = cfg.isolation
        self.yaw_reference = YawReference(cfg.control_period_s, iso.yaw_reference_time_constant_s,
                                          iso.yaw_filter_time_constant_s, iso.yaw_window_s)
        esc = EscMonitor(airframe, cfg.esc) if cfg.use_esc else None
        self.supervisor = Supervisor(airframe, self.table, ObserverIsolator(airframe, iso), esc)
        self.controller = FlightController(airframe, cfg.controller, self.plan)
        self._spins = spin_targets(airframe, self.table) if cfg.controller.spin_descent else {}
        self.allocator: Allocator = self.laws.primary(())
        self.control_mode = "full"
        self.mode = "ground"
        self._att: AttitudeSample | None = None
        self._pos: PositionSample | None = None
        self._esc: EscSample | None = None
        self._esc_t_done = -np.inf
        self._t_prev: float | None = None
        self._prev_rates = (0.0, 0.0, 0.0)
        self._controls = np.zeros(N_MOTORS)
        self._residuals = np.zeros(6)
        self._observer_on = False
        self._snapshot: tuple[float, float, float] | None = None
        self._t_reconf = 0.0
        self._boost_until = 0.0
        self._uncertain: dict[int, float] = {}   # motor -> until when its efficiency is unknown
        self._stuck: dict[int, list[float]] = {}  # stuck motor -> [sum of its rpm speeds, count]
        self._stuck_cols = np.zeros((4, 0))       # B columns of the stuck rotors (per N of isolated thrust)
        self._stuck_idx = np.zeros(0, dtype=int)
        self._partner_gain: dict[int, float] = {}  # healthy partner of a stuck rotor -> command scale
        self._release = False                      # a parachute release was requested this step

    # ----- inputs ------------------------------------------------------------------
    def on_attitude(self, sample: AttitudeSample) -> None:
        self._att = sample

    def on_position(self, sample: PositionSample) -> None:
        self._pos = sample

    def on_esc(self, sample: EscSample) -> None:
        self._esc = sample

    @property
    def failed(self) -> tuple[int, ...]:
        """Known failed motors (1-based, sorted)."""
        return self.supervisor.failed

    def fallback_controls(self) -> np.ndarray:
        """Best-effort hover commands (8,) for the current failed set, prebuilt at start.

        The safe output when a step cannot be computed: thrust first, then roll and
        pitch, then yaw, for the hover wrench (``LawBank.hover_commands``). A lookup,
        no solve; read-only. Stuck rotors are treated as failed (commanded 0).
        """
        return self.laws.hover_commands(self.failed)

    def rebaseline(self, t_s: float) -> None:
        """The last samples and the commands sent meanwhile do not belong together in time.

        Call after the new ATTITUDE sample, before ``step``, when the loop had a gap: its
        own stall (the backlog was dropped), a telemetry gap, a burst of queued messages.
        The vehicle held the last command through the gap, so the jump between the old
        state and the new samples is no evidence of a fault. The detectors start afresh
        instead of judging it: the next step integrates one nominal period, the observer
        and the yaw reference restart from the latest measurements, the isolation and
        ESC evidence windows (persistence counts, filtered residuals, stuck histories)
        are cleared, a pending detection is forgotten, and the motor-lag model restarts
        from the measured rotor speeds (a fresh ESC sample) or else from the steady speed
        of the command in force. Failed set, mixer, hold-off and flight phase are kept.
        """
        self._t_prev = None
        att = self._att
        if att is not None:
            self.observer.reset(att.roll_rad, att.pitch_rad, att.yaw_rad, att.p_rad_s, att.q_rad_s, att.r_rad_s)
            self.yaw_reference.reset(att.r_rad_s)
            self._prev_rates = (att.p_rad_s, att.q_rad_s, att.r_rad_s)
        self.supervisor.disarm()
        if self.supervisor.esc is not None:
            self.supervisor.esc.reset()
        act = self.actuators
        esc = self._esc
        if esc is not None and abs(t_s - esc.t_s) <= REBASELINE_ESC_AGE_S:
            omega = np.asarray(esc.rpm, dtype=float) * RPM_TO_RAD_S
        else:
            omega = act.commanded_speed(self._controls)
        act.omega_rad_s = np.array(omega, dtype=float)
        for m, w in act.stuck.items():
            act.omega_rad_s[m - 1] = w

    def resume(self, t_s: float) -> None:
        """Telemetry stopped and came back; call after the new ATTITUDE sample, before ``step``.

        :meth:`rebaseline`, and observer detections hold off for ``isolation.holdoff_s``
        (the vehicle's own failsafe may have acted during a long gap). The known failed
        set, the mixer and the flight phase stay as they were.
        """
        self.rebaseline(t_s)
        self.supervisor.hold_off(t_s)

    # ----- flight state (the daemon's journal) --------------------------------------
    @property
    def position(self) -> PositionSample | None:
        """The latest position sample given, or None."""
        return self._pos

    def flight_key(self) -> tuple:
        """What the journal must record when it changes (cheap: once per step)."""
        ctrl = self.controller
        return (self.supervisor.failed, self.control_mode, ctrl.phase, ctrl.origin_ned_m,
                tuple(sorted(self.supervisor.stuck)))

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
            "control_mode": self.control_mode, "mode": self.mode, "phase": ctrl.phase,
            "origin_ned_m": list(ctrl.origin_ned_m) if ctrl.origin_ned_m is not None else None,
            "yaw_ref_rad": ctrl.yaw_ref_rad, "altitude_ref_m": ctrl.altitude_ref_m,
            "phase_t_s": ctrl._t_phase, "phase_altitude_m": ctrl._alt_phase_start,
            "descent_rate_m_s": ctrl._descent_rate, "integral": list(ctrl.integral),
            "plan": self.plan.model_dump(),
        }

    def restore_flight(self, state: dict, t_s: float) -> None:
        """Fly on from a journal's :meth:`flight_state` (a restarted daemon, vehicle airborne).

        Call after the first ATTITUDE and position samples, before ``step``: the failed
        set's mixer and control mode, the stuck rotors' thrust, the flight phase with its
        take-off point and references come back (no new take-off); then
        :meth:`resume` (the detectors start from the measurements and hold off).
        """
        failed = tuple(sorted(int(m) for m in state["failed"]))
        stuck = {int(m): float(w) for m, w in state["stuck_rad_s"].items()}
        sup = self.supervisor
        sup.failed = failed
        sup.stuck = dict(stuck)
        sup.healthy = [m not in failed for m in range(1, N_MOTORS + 1)]
        if failed:
            # the mode follows the table, as at the isolation; an emergency stays one
            status = sup.status_of(failed)
            mode = "emergency" if state["control_mode"] == "emergency" else CONTROL_MODES.get(status, "emergency")
            try:
                self._reconfigure(t_s, Reconfiguration(failed, status, mode, stuck), [])
            except Exception:
                sup.failed, sup.stuck, sup.healthy = (), {}, [True] * N_MOTORS  # as fresh as before
                raise
            self._uncertain.clear()
            sup.isolator.uncertain = frozenset()
            for m in range(1, N_MOTORS + 1):
                self.actuators.assume_efficiency(m, None)
        ctrl = self.controller
        ctrl.phase = state["phase"]
        origin = state["origin_ned_m"]
        ctrl.origin_ned_m = tuple(float(x) for x in origin) if origin is not None else None
        ctrl.yaw_ref_rad = float(state["yaw_ref_rad"])
        ctrl.altitude_ref_m = float(state["altitude_ref_m"])
        ctrl._t_phase = float(state["phase_t_s"])
        ctrl._alt_phase_start = float(state["phase_altitude_m"])
        ctrl._descent_rate = float(state["descent_rate_m_s"])
        ctrl.integral = [float(x) for x in state["integral"]]
        if ctrl.phase == "takeoff" and self._pos is not None:
            # the climb goes on from where the vehicle is, not from the last refresh
            ctrl.altitude_ref_m = min(self.plan.altitude_m, max(0.0, ctrl.altitude_of(self._pos.pos_ned_m)))
            ctrl._t_phase = t_s
        self.mode = state["mode"]
        # the command the vehicle holds is unknown: the hover split of the mixer in force
        self._controls = np.clip(np.asarray(self.allocator.allocate(hover_wrench(self.airframe)), dtype=float), 0, 1)
        self._observer_on = False
        self.resume(t_s)

    # ----- one control period ---------------------------------------------------------
    def step(self, t_s: float) -> CoreOutput:
        """Run one control period at vehicle time ``t_s``; see the module docstring."""
        events: list[Event] = []
        att = self._att
        if att is None:
            return CoreOutput(t_s, np.zeros(N_MOTORS), events, self.mode, self._residuals.copy(), self.failed,
                              self.control_mode)
        cfg = self.config
        dt = cfg.control_period_s if self._t_prev is None else t_s - self._t_prev
        if dt <= 0.0:
            dt = cfg.control_period_s
        self._t_prev = t_s
        wrench = self.actuators.advance(dt, self._controls)
        ctrl = self.controller
        pos = self._pos
        pos_m = pos.pos_ned_m if pos is not None else None
        vel = pos.vel_ned_m_s if pos is not None else None
        ctrl.update_phase(t_s, pos_m, vel, att.yaw_rad)
        if (self.control_mode == "yaw_sacrificed" and ctrl.phase in ("takeoff", "hover") and pos_m is not None
                and abs(att.r_rad_s) > cfg.controller.max_spin_rate_rad_s):
            # the remaining rotors cannot stop the spin-up: land while the vehicle is controllable
            ctrl.start_landing(t_s, ctrl.altitude_of(pos_m), cfg.controller.emergency_descent_rate_m_s)
            events.append(Event(t_s, "spin_limit", failed=self.failed,
                                extra={"r_rad_s": round(att.r_rad_s, 3),
                                       "limit_rad_s": cfg.controller.max_spin_rate_rad_s}))
        sup = self.supervisor
        recon: Reconfiguration | None = None
        restart = False
        armed = (ctrl.motors_on and pos_m is not None
                 and ctrl.altitude_of(pos_m) > cfg.isolation.armed_altitude_m)
        if self._boost_until > t_s:
            self._boost_alpha(t_s)
        elif self._boost_until > 0.0:
            self.observer.scale_alpha(1.0)
            self._boost_until = 0.0
        if armed and self._observer_on:
            tx, ty, tz = float(wrench[1]), float(wrench[2]), float(wrench[3])
            omega_r = self.actuators.omega_r
            res = self.observer.update(dt, att.roll_rad, att.pitch_rad, att.yaw_rad,
                                       att.p_rad_s, att.q_rad_s, att.r_rad_s, tx, ty, tz, omega_r)
            p0, q0, r0 = self._prev_rates
            r_dot = self.model.body_accel(p0, q0, r0, tx, ty, tz, omega_r)[2]
            yaw_res = self.yaw_reference.update(dt, att.r_rad_s, r_dot)
            recon, restart = sup.observer_step(t_s, dt, res, yaw_res, self.actuators.omega_rad_s, events)
            self._residuals[:] = res
        elif armed:
            restart = True
            self._observer_on = True
        elif self._observer_on:
            sup.disarm()
            self._observer_on = False
            self._residuals[:] = 0.0
        esc = self._esc
        # evidence only from an rpm sample of this period: one stamped after t_s (beyond
        # time_boot_ms's 1 ms resolution) waits, an old one is not compared with the
        # model's speeds now; so future-stamped samples cannot make the real ones look old
        if (esc is not None and esc.t_s > self._esc_t_done
                and t_s - ESC_MAX_AGE_S <= esc.t_s <= t_s + ESC_STAMP_SLACK_S):
            self._esc_t_done = esc.t_s
            w_meas = np.asarray(esc.rpm, dtype=float) * RPM_TO_RAD_S
            self.actuators.observe_speeds(w_meas)
            for m, acc in self._stuck.items():
                acc[0] += float(w_meas[m - 1])
                acc[1] += 1.0
                self.actuators.set_stuck_speed(m, acc[0] / acc[1])
            if ctrl.motors_on:
                r2 = sup.esc_step(t_s, esc.rpm, self.actuators.omega_rad_s, events)
                recon = r2 or recon
        if events:
            if self._snapshot is None and any(e.kind == "fault_detected" for e in events):
                self._snapshot = ctrl.snapshot()
            if recon is None and any(e.kind in ("detection_cleared", "isolation_rejected") for e in events):
                self._snapshot = None
        if recon is not None:
            self._reconfigure(t_s, recon, events)
            restart = True
        if restart:
            self.observer.reset(att.roll_rad, att.pitch_rad, att.yaw_rad, att.p_rad_s, att.q_rad_s, att.r_rad_s)
            self.yaw_reference.reset(att.r_rad_s)
        self._prev_rates = (att.p_rad_s, att.q_rad_s, att.r_rad_s)

        if ctrl.motors_on:
            v = ctrl.compute(dt, att.roll_rad, att.pitch_rad, att.yaw_rad, att.p_rad_s, att.q_rad_s,
                             att.r_rad_s, pos_m, vel, self.control_mode, self.actuators.omega_r)
            v_arr = np.array(v)
            controls = self.allocator.allocate(v_arr) if not self._stuck else self._allocate_around_stuck(v_arr)
        else:
            v_arr = np.zeros(4)
            controls = np.zeros(N_MOTORS)
        self._controls = controls
        self._update_mode(t_s, events)
        release, self._release = self._release, False
        return CoreOutput(t_s, controls, events, self.mode, self._residuals.copy(), self.failed,
                          self.control_mode, v_arr, release)

    def _boost_alpha(self, t_s: float) -> None:
        """Observer gains after a reconfiguration: a decaying boost plus the known uncertainty."""
        ocfg = self.config.observer
        factor = 1.0 + ocfg.switch_alpha_boost * math.exp(-(t_s - self._t_reconf) / ocfg.switch_boost_time_constant_s)
        ex = ey = 0.0
        for m, until in list(self._uncertain.items()):
            if t_s > until:
                del self._uncertain[m]
                self.actuators.assume_efficiency(m, None)
                self.supervisor.isolator.uncertain = frozenset(self._uncertain)
                continue
            ux, uy = self.actuators.efficiency_uncertainty(m)
            ex, ey = max(ex, 1.25 * ux), max(ey, 1.25 * uy)
        self.observer.scale_alpha(factor, (ex, ey))

    def _stuck_thrusts(self) -> np.ndarray:
        """Isolated thrusts (N) of the stuck rotors, from their measured speeds."""
        kfs = self.airframe.thrust_coefficient
        return np.array([kfs * self.actuators.stuck[i + 1] ** 2 for i in self._stuck_idx])

    def _allocate_around_stuck(self, v: np.ndarray) -> np.ndarray:
        """Allocate ``v - B_k T_k`` over the working rotors; the stuck rotors' thrust is a known constant.

        A stuck rotor is commanded the thrust it gives (so a rotor that comes free keeps
        it); the healthy partner of a spinning stuck rotor keeps the both-spinning
        efficiency, which the allocator (that takes the stuck rotor as failed) does not
        know, hence its command scale ``efficiency_single / efficiency_both``.
        """
        t_stuck = self._stuck_thrusts()
        controls = np.array(self.allocator.allocate(v - self._stuck_cols @ t_stuck), dtype=float)
        for p, gain in self._partner_gain.items():
            controls[p - 1] = min(1.0, controls[p - 1] * gain)
        controls[self._stuck_idx] = np.clip(t_stuck / self.airframe.max_thrust_n, 0.0, 1.0)
        return controls

    def _set_stuck(self, stuck: dict[int, float]) -> None:
        af = self.airframe
        for m, w in stuck.items():
            self._stuck.setdefault(m, [w, 1.0])
        self._stuck_idx = np.array(sorted(m - 1 for m in self._stuck), dtype=int)
        dead = [m for m in self.supervisor.failed if m not in self._stuck]
        self._stuck_cols = effectiveness_matrix(af, dead)[:, self._stuck_idx]
        coax = af.coaxial
        w_stop = 0.1 * af.hover_speed_rad_s
        self._partner_gain = {}
        if coax.efficiency_both != coax.efficiency_single:
            for m in self._stuck:
                p = self.actuators.partner_of(m)
                if p not in self.supervisor.failed and self._stuck[m][0] / self._stuck[m][1] > w_stop:
                    self._partner_gain[p] = coax.efficiency_single / coax.efficiency_both

    def _hover_feasible_around_stuck(self) -> bool:
        """Can the working rotors hold the hover wrench with the stuck rotors' thrust added?"""
        v = hover_wrench(self.airframe) - self._stuck_cols @ self._stuck_thrusts()
        c = self.allocator.allocate(v)
        err = self.allocator.wrench_of(c)[:3] - v[:3]
        return bool(abs(err[0]) < 1e-3 * self.airframe.weight_n and np.abs(err[1:]).max() < 1e-4)

    def _reconfigure(self, t_s: float, recon: Reconfiguration, events: list[Event]) -> None:
        """Switch mixer, observer model and control mode to ``recon`` (bumpless)."""
        self.allocator = self.laws.allocator(recon.failed, emergency=recon.control_mode == "emergency")
        act = self.actuators
        if recon.stuck:
            act.set_failed(recon.failed, recon.stuck)
            self._set_stuck(recon.stuck)
            if recon.control_mode != "emergency" and not self._hover_feasible_around_stuck():
                # the others cannot balance the stuck thrust at hover: descend as well as possible
                recon = Reconfiguration(recon.failed, recon.status, "emergency", recon.stuck)
                self.allocator = self.laws.best_effort(recon.failed)
                events.append(Event(t_s, "emergency_mode", failed=recon.failed,
                                    extra={"status": recon.status, "reason": "stuck rotor thrust cannot be balanced",
                                           "stuck": sorted(recon.stuck)}))
        new = [m for m in recon.failed if m not in act.failed]
        coax = self.airframe.coaxial
        if self._esc_t_done == -np.inf and coax.efficiency_both != coax.efficiency_single:
            # no rpm: a cut rotor may coast, and while it spins its partner keeps the
            # both-spinning efficiency; that much thrust is unknown until it must have stopped.
            # Model the middle of the interval (half the error whether the rotor brakes or
            # coasts), widen alpha by the uncertainty and ask the isolator for more evidence
            # before it names that partner.
            for m in new:
                p = act.partner_of(m)
                if p not in recon.failed:
                    self._uncertain[p] = t_s + 1.2 * act.coast_time_s(m)
                    act.assume_efficiency(p, 0.5 * (coax.efficiency_both + coax.efficiency_single))
        for m in recon.failed:
            if self._uncertain.pop(m, None) is not None:
                act.assume_efficiency(m, None)
        self.supervisor.isolator.uncertain = frozenset(self._uncertain)
        act.set_failed(recon.failed, {m: act.stuck.get(m, w) for m, w in recon.stuck.items()})
        self._t_reconf = t_s
        self._boost_until = max([t_s + 5.0 * self.config.observer.switch_boost_time_constant_s,
                                 *self._uncertain.values()])
        if self._snapshot is not None:
            self.controller.restore(self._snapshot)
            self._snapshot = None
        was_emergency = self.control_mode == "emergency"
        self.control_mode = recon.control_mode
        ctrl = self.controller
        if recon.control_mode == "emergency" and ctrl.motors_on and self._pos is not None:
            alt = ctrl.altitude_of(self._pos.pos_ned_m)
            spin = self._spins.get(recon.failed) if alt >= self.config.controller.spin_min_altitude_m else None
            response = emergency_response(recon.status, spin is not None, alt, self.config.parachute)
            if response is EmergencyResponse.RELEASE:
                ctrl.cut_motors(t_s)
                self._release = True
                events.append(Event(t_s, "parachute_release", failed=recon.failed,
                                    extra={"status": recon.status, "altitude_m": round(alt, 2)}))
            elif response is EmergencyResponse.SPIN and spin is not None:
                r = self._att.r_rad_s if self._att is not None else 0.0
                target = spin.with_sign(-1.0 if r > 0.0 else 1.0)   # keep the way it turns (r about z down)
                ctrl.start_spin(t_s, alt, target)
                events.append(Event(t_s, "spinning_descent", failed=recon.failed,
                                    extra={"spin_rate_rad_s": round(target.spin_rate_rad_s, 2),
                                           "tilt_deg": round(math.degrees(target.tilt_rad), 1)}))
            elif not was_emergency:
                ctrl.start_landing(t_s, alt, self.config.controller.emergency_descent_rate_m_s)

    def _update_mode(self, t_s: float, events: list[Event]) -> None:
        phase = self.controller.phase
        if phase in ("ground", "landed", "parachute"):
            mode = phase
        elif self.control_mode == "emergency":
            mode = "emergency"
        elif phase == "hover" and self.control_mode == "yaw_sacrificed":
            mode = "yaw_sacrificed"
        else:
            mode = phase
        if mode != self.mode:
            events.append(Event(t_s, "mode_changed", failed=self.failed,
                                extra={"mode": mode, "previous": self.mode, "control_mode": self.control_mode}))
            if mode == "landed":
                events.append(Event(t_s, "landed", failed=self.failed))
            self.mode = mode
