r"""The supervisor: the state machine that carries the vehicle through successive faults.

States (DESIGN.md section 1, issue 4)::

    monitor --detection--> detected --isolation--> (isolated) --> reconfigured --hold-off--> monitor
                              |  \--clear / reject--> monitor
                              \--ESC isolation (any state) --> reconfigured

Each isolation grows the known failed set and selects that set's mixer from the
offline table. The set's status decides the flight mode: ``controllable`` keeps full
control, ``yaw_sacrificed`` enters the degraded mode (thrust, roll and pitch only),
anything else (``equilibrium_only``, ``uncontrollable``, or more failures than the
table holds) enters the emergency mode. After each reconfiguration the diagnosis is
reset and the observer channel holds off for ``holdoff_s``, then restarts from the
measurements (the paper's supervision unit, section IV.B.1).

The supervisor only decides; :class:`ftc_service.core.FlightCore` applies a
:class:`Reconfiguration` (allocator, observer model, controller mode).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from mixers.airframe import N_MOTORS, Airframe
from mixers.errors import MixersError
from mixers.table import MixerTable
from ftc_service.events import Event
from ftc_service.isolation import EscMonitor, IsolationConfig, ObserverIsolator, Verdict

CONTROL_MODES = {"controllable": "full", "yaw_sacrificed": "yaw_sacrificed"}


@dataclass(frozen=True, slots=True)
class Reconfiguration:
    """A new failed set to fly with: its table status and the resulting control mode."""

    failed: tuple[int, ...]
    status: str           # table status, "uncontrollable" if the table has no entry
    control_mode: str     # "full" | "yaw_sacrificed" | "emergency"
    stuck: dict[int, float] = field(default_factory=dict)   # failed motors stuck at a speed (rad/s)


class Supervisor:
    """Fault-handling state machine over the observer and ESC channels.

    Parameters
    ----------
    airframe, table
        The vehicle and its offline mixer table.
    isolation
        The observer channel (thresholds, timing).
    esc
        The ESC channel, or ``None`` to use the observer alone.
    """

    def __init__(self, airframe: Airframe, table: MixerTable, isolation: ObserverIsolator,
                 esc: EscMonitor | None) -> None:
        self.airframe = airframe
        self.table = table
        self.isolator = isolation
        self.esc = esc
        self.config: IsolationConfig = isolation.config
        self.failed: tuple[int, ...] = ()
        self.stuck: dict[int, float] = {}     # failed motors whose rotor is stuck -> its speed (rad/s)
        self.healthy = [True] * N_MOTORS
        self.state = "monitor"
        self._holdoff_until = -1.0
        self._detected_t: float | None = None

    def status_of(self, failed: Sequence[int]) -> str:
        """The table status of a failed set (``uncontrollable`` if not in the table)."""
        if not failed:
            return "controllable"
        try:
            return self.table.entry(failed).status
        except MixersError:
            return "uncontrollable"

    @property
    def holding_off(self) -> bool:
        return self.state == "reconfigured"

    def observer_step(self, t_s: float, dt_s: float, residuals: Sequence[float], yaw_residual: float,
                      omega_rad_s, events: list[Event]) -> tuple[Reconfiguration | None, bool]:
        """Feed one observer sample. Returns (reconfiguration or None, restart_observer).

        ``restart_observer`` asks the core to restart the observer from the measurements
        (end of a hold-off, a cleared or rejected detection).
        """
        if self.state == "reconfigured":
            if t_s < self._holdoff_until:
                return None, False
            self.state = "monitor"
            self.isolator.reset()
            return None, True
        v = self.isolator.update(t_s, dt_s, residuals, yaw_residual, self.healthy, omega_rad_s)
        if v is None:
            return None, False
        return self._on_verdict(t_s, v, events)

    def _on_verdict(self, t_s: float, v: Verdict, events: list[Event]) -> tuple[Reconfiguration | None, bool]:
        if v.kind == "detected":
            self.state = "detected"
            self._detected_t = t_s
            events.append(Event(t_s, "fault_detected", failed=self.failed, source="observer", extra=v.extra))
            return None, False
        if v.kind in ("cleared", "rejected"):
            self.state = "monitor"
            kind = "detection_cleared" if v.kind == "cleared" else "isolation_rejected"
            events.append(Event(t_s, kind, failed=self.failed, source="observer", extra=v.extra))
            return None, True
        assert v.kind == "isolated" and v.motor is not None
        extra = dict(v.extra)
        if self._detected_t is not None:
            extra["detected_s"] = round(self._detected_t, 6)
        return self._isolate(t_s, [v.motor], "observer", events, extra), False

    def esc_step(self, t_s: float, rpm, expected_rad_s, events: list[Event]) -> Reconfiguration | None:
        """Feed one ESC sample (rpm of motors 1..8 and the modelled speeds in rad/s)."""
        if self.esc is None:
            return None
        found = self.esc.update_kinds(rpm, expected_rad_s, self.healthy)
        if not found:
            return None
        stuck = {m: self.esc.stuck_speed_rad_s[m] for m, kind in found if kind == "stuck"}
        for m, kind in found:
            extra = {"fault": "stuck", "speed_rad_s": round(stuck[m], 2)} if kind == "stuck" else {}
            events.append(Event(t_s, "fault_detected", motor=m, failed=self.failed, source="esc", extra=extra))
        return self._isolate(t_s, [m for m, _ in found], "esc", events, {}, stuck)

    def _isolate(self, t_s: float, motors: list[int], source: str, events: list[Event],
                 extra: dict, stuck: dict[int, float] | None = None) -> Reconfiguration | None:
        new = [m for m in motors if self.healthy[m - 1]]
        for m in motors:
            if not self.healthy[m - 1]:
                events.append(Event(t_s, "isolation_rejected", motor=m, failed=self.failed, source=source,
                                    extra={"reason": f"motor {m} is already known failed"}))
        if not new:
            return None
        failed = tuple(sorted(set(self.failed) | set(new)))
        stuck = stuck or {}
        for m in new:
            ex = {**extra, "fault": "stuck", "speed_rad_s": round(stuck[m], 2)} if m in stuck else extra
            events.append(Event(t_s, "fault_isolated", motor=m, failed=failed, source=source, extra=ex))
        self.failed = failed
        self.stuck.update({m: w for m, w in stuck.items() if m in new})
        for m in new:
            self.healthy[m - 1] = False
        status = self.status_of(failed)
        mode = CONTROL_MODES.get(status, "emergency")
        events.append(Event(t_s, "mixer_switched", failed=failed, source=source,
                            extra={"status": status, "control_mode": mode}))
        if mode == "yaw_sacrificed":
            events.append(Event(t_s, "degraded_mode", failed=failed, extra={"status": status}))
        elif mode == "emergency":
            events.append(Event(t_s, "emergency_mode", failed=failed, extra={"status": status}))
        self.isolator.reset()
        self.state = "reconfigured"
        self._holdoff_until = t_s + self.config.holdoff_s
        self._detected_t = None
        return Reconfiguration(failed, status, mode, dict(self.stuck))

    def hold_off(self, t_s: float) -> None:
        """Hold observer detections off for ``holdoff_s`` from ``t_s`` (as after a switch),
        forgetting a pending detection; used when telemetry returns after a gap."""
        self.disarm()
        self.state = "reconfigured"
        self._holdoff_until = t_s + self.config.holdoff_s

    def disarm(self) -> None:
        """Forget a pending detection (the observer channel stops, e.g. near the ground)."""
        self.isolator.reset()
        if self.state == "detected":
            self.state = "monitor"
        self._detected_t = None
