"""Motor faults: the kinds, the active ones, and the ones scheduled for later."""

from __future__ import annotations

__all__ = ["FAULT_KINDS", "Faults", "ScheduledFault"]

from collections.abc import Iterator
from typing import Any

import numpy as np

from sitl import physics as ph
from sitl.errors import PlantError
from sitl.plant_parts.motors import Motors

FAULT_KINDS = ("ok", "off", "stuck", "partial", "prop_loss")

#: (time in ns, order of scheduling, motor, kind, effectiveness, source)
ScheduledFault = tuple[int, int, int, str, float | None, str]


class Faults:
    """Active faults (motor -> (kind, effectiveness)) and the schedule, applied to the motors."""

    def __init__(self, motors: Motors, off_mode: str) -> None:
        self.motors = motors
        self.off_mode = off_mode
        self.active: dict[int, tuple[str, float]] = {}
        self.schedule: list[ScheduledFault] = []
        self.seq = 0

    def check(self, motor: int, kind: str, effectiveness: float | None) -> float:
        """The effectiveness of fault ``kind`` on ``motor``; PlantError if either is not valid."""
        n_motors = self.motors.n
        if isinstance(motor, bool) or not isinstance(motor, (int, np.integer)) or not 1 <= motor <= n_motors:
            raise PlantError(f"motor {motor!r} is not a motor number 1..{n_motors}")
        if kind not in FAULT_KINDS:
            raise PlantError(f"unknown fault kind {kind!r}; use one of {', '.join(FAULT_KINDS)}")
        if kind == "partial":
            if effectiveness is None or not 0.0 <= float(effectiveness) <= 1.0:
                raise PlantError("a partial fault needs an effectiveness in [0, 1]")
            return float(effectiveness)
        return {"ok": 1.0, "off": 0.0, "stuck": 1.0, "prop_loss": 0.0}[kind]

    def apply(self, motor: int, kind: str, effectiveness: float | None, source: str,
              requested_t_s: float | None, t_s: float) -> dict[str, Any]:
        """Apply a fault to the motors now; its truth record (``fault_unchanged`` if the motor has it already)."""
        eff = self.check(motor, kind, effectiveness)
        if kind != "ok" and self.active.get(motor) == (kind, eff):
            return {"t_s": round(t_s, 6), "kind": "fault_unchanged", "motor": int(motor), "type": kind,
                    "source": source}
        i = motor - 1
        if kind == "ok":
            self.active.pop(motor, None)
        else:
            self.active[motor] = (kind, eff)
        gain = {"ok": 1.0, "off": 1.0, "stuck": 1.0, "partial": eff, "prop_loss": 0.0}[kind]
        mode = ph.MODE_LAG
        if kind == "stuck":
            mode = ph.MODE_STUCK
        elif kind == "off" and self.off_mode == "freewheel":
            mode = ph.MODE_FREEWHEEL
        self.motors.set_fault(i, gain, mode)
        record: dict[str, Any] = {"t_s": round(t_s, 6),
                                  "kind": "fault_cleared" if kind == "ok" else "fault_injected",
                                  "motor": int(motor), "type": kind, "source": source}
        if kind == "partial":
            record["effectiveness"] = eff
        if requested_t_s is not None:
            record["requested_t_s"] = round(float(requested_t_s), 6)
        return record

    def add(self, t_s: float, motor: int, kind: str, effectiveness: float | None, source: str) -> None:
        """Schedule a fault at simulated time ``t_s``."""
        self.check(motor, kind, effectiveness)
        self.seq += 1
        self.schedule.append((round(float(t_s) * 1e9), self.seq, int(motor), kind, effectiveness, source))
        self.schedule.sort()

    def due(self, now_ns: int) -> Iterator[ScheduledFault]:
        """Take the scheduled faults due at ``now_ns`` off the schedule, first due first."""
        while self.schedule and self.schedule[0][0] <= now_ns:
            yield self.schedule.pop(0)

    def next_ns(self) -> int | None:
        """When the next scheduled fault is due (None: none is)."""
        return self.schedule[0][0] if self.schedule else None

    def quiet_until(self, t_end_ns: int) -> bool:
        """No scheduled fault falls in (now, ``t_end_ns``]."""
        return not self.schedule or self.schedule[0][0] > t_end_ns
