"""The parachute: release (accepted or refused), the delay before the canopy leaves, its inflation."""

from __future__ import annotations

__all__ = ["INFLATION_STEPS", "Parachute"]

from sitl import physics as ph
from sitl.plant_parts.body import RigidBody
from sitl.plant_parts.config import PlantConfig
from sitl.plant_parts.events import Events

#: the canopy's drag area grows in this many steps over parachute_inflation_s
INFLATION_STEPS = 10


class Parachute:
    """A parachute as ArduPilot's (``parachute = false``: none fitted); its drag acts through ``prm[P_CHUTE_K]``."""

    def __init__(self, body: RigidBody, cfg: PlantConfig, events: Events) -> None:
        self.body = body
        self.config = cfg
        self.events = events
        self.k_full = 0.5 * cfg.parachute_air_density_kg_m3 * cfg.parachute_drag_area_m2
        self.released_ns: int | None = None   # release accepted (motors cut) at
        self.open_ns: int | None = None       # canopy starts to open at
        self.next_ns: int | None = None       # next step of the inflation ramp

    def is_open(self, now_ns: int) -> bool:
        """Has the canopy started to open (its drag acts)?"""
        return self.open_ns is not None and now_ns >= self.open_ns

    def release(self, now_ns: int, on_ground: bool, source: str) -> tuple[bool, str]:
        """Release now if it may be (see ``Plant.release_parachute``); (accepted, reason), told as a truth record."""
        cfg = self.config
        alt = -float(self.body.x[2])
        reason = ""
        if not cfg.parachute:
            reason = "no parachute fitted"
        elif self.released_ns is not None:
            reason = "already released"
        elif on_ground:
            reason = "on the ground"
        elif alt < cfg.parachute_min_altitude_m:
            reason = f"below the minimum altitude ({alt:.1f} m < {cfg.parachute_min_altitude_m} m)"
        accepted = not reason
        self.events.emit({"t_s": round(now_ns * 1e-9, 6), "kind": "parachute_release", "source": source,
                          "accepted": accepted, "altitude_m": round(alt, 3), **({"reason": reason} if reason else {})})
        if accepted:
            self.released_ns = now_ns
            self.open_ns = now_ns + round(cfg.parachute_delay_s * 1e9)
            self.next_ns = self.open_ns
        return accepted, reason or "released"

    def inflate(self, now_ns: int) -> None:
        """One step of the inflation ramp (the first: the canopy is out, a ``parachute_deployed`` record)."""
        cfg = self.config
        assert self.open_ns is not None
        if now_ns == self.open_ns:
            self.events.emit({"t_s": round(now_ns * 1e-9, 6), "kind": "parachute_deployed",
                              "altitude_m": round(-float(self.body.x[2]), 3)})
        span = round(cfg.parachute_inflation_s * 1e9)
        frac = 1.0 if span <= 0 else min(1.0, (now_ns - self.open_ns) / span + 1.0 / INFLATION_STEPS)
        self.body.prm[ph.P_CHUTE_K] = self.k_full * frac
        self.next_ns = None if frac >= 1.0 else now_ns + max(1, span // INFLATION_STEPS)

    def quiet_until(self, t_end_ns: int) -> bool:
        """No inflation step falls in (now, ``t_end_ns``]."""
        return self.next_ns is None or self.next_ns > t_end_ns
