"""The observe-only core: octo-ftc's detector and supervisor over an autopilot's own commands.

With an autopilot in the loop (the daemon's ``ardupilot`` backend,
:mod:`ftc_service.runtime.backends.ardupilot`) octo-ftc flies nothing: the autopilot's
controller and mixer make the motor commands, and the daemon reads them back (ArduPilot's
SERVO_OUTPUT_RAW through its thrust curve). :class:`FaultMonitor` is a
:class:`ftc_service.control.core.FlightCore` whose period keeps only the observing half:
(1) the actuator model advances over the last interval with the command the autopilot
held (:meth:`FaultMonitor.on_command`), (3) the detector judges the period's telemetry and
that wrench, (4) the supervisor grows the failed set, (5) a reconfiguration retunes the
detector and the actuator model. No flight plan phase is advanced, no wrench is computed
and no allocation is sent: ``CoreOutput.controls`` is the autopilot's command, for the
series and the residual reports. The core's ``mixer_switched`` becomes ``mixer_requested``:
the autopilot's mixer changes only when its script confirms it.

The direct path (:meth:`FlightCore.step`) is untouched: the monitor is a subclass that
replaces ``step`` only, so the regression floats of the direct-actuator daemon cannot move.
"""

from __future__ import annotations

__all__ = ["ARMED_THRUST_FRACTION", "FaultMonitor"]

import numpy as np

from ftc_service.control.core import CoreOutput, FlightCore
from ftc_service.control.detectors.base import DetectorInput
from ftc_service.control.events import Event
from ftc_service.control.modes import FlightMode

#: A command above this fraction of full thrust on some motor: the autopilot spins the
#: motors (armed). ArduPilot's MOT_SPIN_ARM gives about 0.1 % of full thrust at 1000-2000 us.
ARMED_THRUST_FRACTION = 1e-3
#: Height above the EKF origin (m) under which an armed vehicle is still on the ground.
AIRBORNE_HEIGHT_M = 0.3


def _requested(event: Event) -> Event:
    """The core's ``mixer_switched`` is only a wish here: the autopilot's mixer is switched
    when its script confirms it (the backend reports ``mixer_switched`` then)."""
    if event.kind != "mixer_switched":
        return event
    return Event(event.t_s, "mixer_requested", event.motor, event.failed, event.source, event.extra)


class FaultMonitor(FlightCore):
    """The observe-only period of the module docstring (same constructor as FlightCore).

    The autopilot's command for the last interval comes from :meth:`on_command` before each
    :meth:`step`; the height is measured from the autopilot's EKF origin (ArduPilot's
    LOCAL_POSITION_NED is relative to it; its origin is the arming point of a SITL flight).
    """

    _gap = False

    @property
    def last_attitude_s(self) -> float | None:
        """The time of the latest ATTITUDE sample given (s), or None."""
        att = self._samples.att
        return att.t_s if att is not None else None

    def mark_gap(self) -> None:
        """A period was skipped (no motor output of its time): the next step re-baselines,
        so the jump across the gap is never judged."""
        self._gap = True

    def on_command(self, controls: np.ndarray) -> None:
        """The normalised thrusts (n,), airframe numbering, the autopilot held since the last step."""
        self._controls = np.asarray(controls, dtype=float)

    def step(self, t_s: float) -> CoreOutput:
        """Judge one period at vehicle time ``t_s`` (module docstring); nothing is allocated."""
        events: list[Event] = []
        samples = self._samples
        att = samples.att
        held = self._controls
        if att is None:
            return CoreOutput(t_s, held.copy(), events, self.mode, self.detector.residuals.copy(), self.failed,
                              self.control_mode)
        if self._gap:
            self._gap = False
            self.rebaseline(t_s)
        dt = self._period(t_s)
        act = self.actuators
        wrench = act.advance(dt, held)
        pos_m, _vel = samples.position_floats()
        motors_on = bool(held.max() > ARMED_THRUST_FRACTION) if held.shape == (self.airframe.n_motors,) else False
        height = -pos_m[2] if pos_m is not None and motors_on else None
        esc = self._period_esc(t_s)
        verdicts = self.detector.step(DetectorInput(
            t_s, dt, att, esc, height, motors_on, held, wrench, act.omega_rad_s, act.omega_r,
            self.supervisor.failed, samples.fresh_vel_down()))
        recon = self._judge(t_s, verdicts, events) if verdicts else None
        if recon is not None:
            self._reconfigure(t_s, recon, events)
        if events:
            events = [_requested(e) for e in events]
        self._observe_mode(t_s, motors_on, height, events)
        return CoreOutput(t_s, held.copy(), events, self.mode, self.detector.residuals.copy(), self.failed,
                          self.control_mode, np.zeros(4), False)

    def _observe_mode(self, t_s: float, motors_on: bool, height: float | None, events: list[Event]) -> None:
        """The mode reported: hover while the autopilot flies (armed and airborne), else ground."""
        airborne = motors_on and height is not None and height > AIRBORNE_HEIGHT_M
        mode = FlightMode.HOVER if airborne else FlightMode.GROUND
        if mode is not self.mode:
            events.append(Event(t_s, "mode_changed", failed=self.failed,
                                extra={"mode": mode.value, "previous": self.mode.value,
                                       "control_mode": self.control_mode.value}))
            self.mode = mode
