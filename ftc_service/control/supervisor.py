r"""The supervisor: the known failed set, and what each isolation does to it.

Each isolation a detector reports (:class:`ftc_service.control.detectors.base.Verdict`) grows the
known failed set. The supervisor looks the new set up in the offline table (its
status) and asks the allocation strategy what the set does
(:meth:`ftc_service.control.allocation.AllocationStrategy.plan`): octo-ftc's table strategy
switches to the set's mixer, and the status decides the control mode
(``controllable`` keeps full control, ``yaw_sacrificed`` enters the degraded mode,
anything else, ``equilibrium_only``, ``uncontrollable`` or more failures than the
table holds, the emergency mode); a baseline may keep its mixer and only report the
failure (event ``failure_unhandled``).

Events, in this order: ``isolation_rejected`` for a motor already known failed,
``fault_isolated`` per new motor, then ``mixer_switched`` (with ``degraded_mode`` or
``emergency_mode``) or ``failure_unhandled``.

The supervisor only decides; :class:`ftc_service.control.core.FlightCore` applies the
:class:`~ftc_service.control.allocation.Reconfiguration` (allocation, observer model,
controller mode). The detectors' own state machines (the octo observer's hold-off
after a switch) live in the detectors.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from mixers.errors import MixersError
from mixers.table import MixerTable
from ftc_service.control.allocation import AllocationStrategy, Reconfiguration
from ftc_service.control.events import Event
from ftc_service.control.modes import CONTROL_MODE_OF_STATUS, ControlMode, TableStatus

__all__ = ["CONTROL_MODES", "Reconfiguration", "Supervisor"]

#: Table status -> control mode (any other status flies in an emergency).
CONTROL_MODES = CONTROL_MODE_OF_STATUS


class Supervisor:
    """The known failed set and the reconfiguration each isolation asks for.

    Parameters
    ----------
    table
        The offline mixer table (the statuses).
    allocation
        The allocation strategy, asked what a new failed set does.
    """

    def __init__(self, table: MixerTable, allocation: AllocationStrategy) -> None:
        self.table = table
        self.allocation = allocation
        self.failed: tuple[int, ...] = ()
        self.stuck: dict[int, float] = {}     # failed motors whose rotor is stuck -> its speed (rad/s)

    @property
    def healthy(self) -> list[bool]:
        """Per motor 1..n (the table's airframe): not known failed."""
        return [m not in self.failed for m in range(1, self.table.n_motors + 1)]

    def status_of(self, failed: Sequence[int]) -> TableStatus:
        """The table status of a failed set (``uncontrollable`` if not in the table)."""
        if not failed:
            return TableStatus.CONTROLLABLE
        try:
            return TableStatus(self.table.entry(failed).status)
        except MixersError:
            return TableStatus.UNCONTROLLABLE

    def restore(self, failed: tuple[int, ...], stuck: Mapping[int, float]) -> None:
        """Know ``failed`` (and its stuck rotors) without an isolation: a journal's state."""
        self.failed = tuple(sorted(failed))
        self.stuck = dict(stuck)

    def isolate(self, t_s: float, motors: Sequence[int], source: str, events: list[Event],
                extra: dict[str, Any], stuck: Mapping[int, float] | None = None) -> Reconfiguration | None:
        """Motors isolated by ``source``: the new failed set's reconfiguration, or None if none is new."""
        new = [m for m in motors if m not in self.failed]
        for m in motors:
            if m in self.failed:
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
        status = self.status_of(failed)
        plan = self.allocation.plan(failed, status)
        mode = plan.control_mode
        if not plan.switches:
            events.append(Event(t_s, "failure_unhandled", failed=failed, source=source,
                                extra={"status": status, "control_mode": mode, "reason": plan.reason}))
            return Reconfiguration(failed, status, mode, dict(self.stuck), switched=False)
        events.append(Event(t_s, "mixer_switched", failed=failed, source=source,
                            extra={"status": status, "control_mode": mode}))
        if mode == ControlMode.YAW_SACRIFICED:
            events.append(Event(t_s, "degraded_mode", failed=failed, extra={"status": status}))
        elif mode == ControlMode.EMERGENCY:
            events.append(Event(t_s, "emergency_mode", failed=failed, extra={"status": status}))
        return Reconfiguration(failed, status, mode, dict(self.stuck))
