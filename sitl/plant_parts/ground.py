"""Ground contact and crashes: take-off and touchdown are judged here, and a tilt past the limit in flight."""

from __future__ import annotations

__all__ = ["GroundContact"]

import math
from typing import Any

from sitl import physics as ph
from sitl.plant_parts.body import RigidBody
from sitl.plant_parts.config import PlantConfig
from sitl.plant_parts.events import Events


class GroundContact:
    """On the ground or in the air, crashed or not (the vehicle rests on the ground at first)."""

    def __init__(self, body: RigidBody, cfg: PlantConfig, events: Events) -> None:
        self.body = body
        self.config = cfg
        self.events = events
        self.grounded = True
        self.crashed = False
        self.crash_reason: str | None = None
        # r22 (cos of the tilt) below which Plant.lockstep hands the step to check_tilt's exact test:
        # cos(limit) plus a margin far above the rounding of acos and degrees
        self.tilt_check = math.cos(math.radians(cfg.crash_tilt_deg)) + 1e-6

    def check_tilt(self, t_s: float) -> None:
        """Crash (``"tilt"``) if the tilt is past ``crash_tilt_deg``."""
        if self.body.tilt_deg() > self.config.crash_tilt_deg:
            self.crash(t_s, "tilt", tilt_deg=round(self.body.tilt_deg(), 2))

    def touchdown(self, t_s: float, chute: bool) -> None:
        """The vehicle met the ground: a crash if too fast or too tilted, else it settles (``chute``: under an open canopy)."""
        x = self.body.x
        speed = float(x[5])
        tilt = self.body.tilt_deg()
        where = {"pos_ned_m": self.body.position_rounded()}
        limit = self.config.parachute_landing_speed_m_s if chute else self.config.crash_speed_m_s
        if speed > limit:
            self.crash(t_s, "impact", speed_m_s=round(speed, 3), tilt_deg=round(tilt, 2), parachute=chute, **where)
        elif tilt > self.config.crash_tilt_deg and not chute:
            self.crash(t_s, "tilt", speed_m_s=round(speed, 3), tilt_deg=round(tilt, 2), parachute=chute, **where)
        else:
            self.settle()
            self.events.emit({"t_s": round(t_s, 6), "kind": "touchdown", "speed_m_s": round(speed, 3),
                              "parachute": chute, **where})

    def settle(self) -> None:
        """Rest level on the ground, keeping the heading."""
        x = self.body.x
        yaw = ph.quat_to_euler(x[6:10])[2]
        x[2] = 0.0
        x[3:6] = 0.0
        x[6:10] = ph.euler_to_quat(0.0, 0.0, yaw)
        x[10:13] = 0.0
        self.grounded = True

    def crash(self, t_s: float, reason: str, **extra: Any) -> None:
        x = self.body.x
        self.crashed = True
        self.crash_reason = reason
        if x[2] >= 0.0:
            x[2] = 0.0
        x[3:6] = 0.0
        x[10:13] = 0.0
        extra.setdefault("pos_ned_m", self.body.position_rounded())
        self.events.emit({"t_s": round(t_s, 6), "kind": "crash", "reason": reason, **extra})
