"""The vertical profiles of take-off and landing: the climb, the descent and the touchdown.

The take-off climbs at ``climb_rate_m_s`` near the ground, faster high up (:func:`rate_at`),
then approaches the target altitude exponentially (:func:`climb`). A normal landing descends at ``descent_rate_m_s`` near the ground and faster high up
(:func:`rate_at`, as the take-off climb); a forced one (an emergency, a spinning descent,
after a parachute release) at a constant rate. Horizontally the reference stops at the
guidance deceleration and holds the stop point. Low and slow for ``touchdown_time_s``:
landed.
"""

from __future__ import annotations

from ftc_service.control.flight.reference import TrackedReference
from ftc_service.control.flight.settings import ControllerConfig
from ftc_service.control.guidance import slew

__all__ = ["Descent", "climb", "rate_at"]


def rate_at(config: ControllerConfig, height_m: float, slow: float, fast: float) -> float:
    """Climb or descent rate at ``height_m``: ``slow`` below ``fast_above_m``, growing 0.5 m/s per m to ``fast``."""
    return min(fast, max(slow, slow + 0.5 * (height_m - config.fast_above_m)))


def climb(config: ControllerConfig, ref: TrackedReference, target_m: float, dt: float, alt: float) -> bool:
    """Move ``ref`` up by ``dt`` (s) towards ``target_m`` (m); with it and the vehicle's height
    ``alt`` within ``hover_tolerance_m`` the climb is over (True; ``ref`` holds the target)."""
    # climb at the height's rate, then approach the target altitude exponentially
    # (time constant climb_blend_s) instead of stopping the reference dead
    cfg, target = config, target_m
    cap = rate_at(cfg, ref.altitude_ref_m, cfg.climb_rate_m_s, cfg.climb_fast_rate_m_s)
    rate = min(cap, (target - ref.altitude_ref_m) / cfg.climb_blend_s)
    ref.altitude_ref_m = min(target, ref.altitude_ref_m + rate * dt)
    ref.altitude_rate_ref_m_s = rate
    if target - ref.altitude_ref_m < 0.2 * cfg.hover_tolerance_m and abs(alt - target) < cfg.hover_tolerance_m:
        ref.altitude_ref_m, ref.altitude_rate_ref_m_s = target, 0.0
        return True
    return False


class Descent:
    """The descent in force: where it began, its rate, whether normal (``fast``) or forced, the touchdown timer."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.start_altitude_m = 0.0   # altitude where the landing began
        self.rate_m_s = config.descent_rate_m_s
        self.fast = False             # a normal landing: faster high up
        self.forced = False           # a descent the core started (emergency): only land() is accepted
        self._down_since: float | None = None

    def begin(self, altitude_m: float, rate_m_s: float, *, fast: bool, forced: bool) -> float:
        """Start descending from ``altitude_m`` (m, up); the altitude the reference starts at."""
        self.start_altitude_m = max(0.0, altitude_m)
        self.rate_m_s = rate_m_s
        self.fast = fast
        self.forced = forced
        self._down_since = None
        return self.start_altitude_m

    def step(self, t_s: float, dt: float, ref: TrackedReference, spinning: bool, alt: float, vel_ned_m_s) -> bool:
        """Move ``ref`` on by ``dt`` (s) (no step of the rate while ``spinning``); landed now?
        ``alt`` is the vehicle's height (m), ``vel_ned_m_s`` its velocity sample."""
        cfg = self.config
        # horizontally: stop at the guidance deceleration, hold the stop point
        (vn, ve, _), (an, ae, _) = slew((ref.ref_vel_ne_m_s[0], ref.ref_vel_ne_m_s[1], 0.0), (0.0, 0.0, 0.0),
                                        cfg.guidance_accel_m_s2, dt)
        ref.ref_ne_m = [ref.ref_ne_m[0] + 0.5 * (ref.ref_vel_ne_m_s[0] + vn) * dt,
                        ref.ref_ne_m[1] + 0.5 * (ref.ref_vel_ne_m_s[1] + ve) * dt]
        ref.ref_vel_ne_m_s, ref.ref_acc_ne_m_s2 = [vn, ve], [an, ae]
        rate = self.rate_m_s
        if self.fast:
            rate = rate_at(cfg, ref.altitude_ref_m, rate, max(rate, cfg.descent_fast_rate_m_s))
        if spinning:   # no step of the rate reference: it would cut the thrust at once
            rate = min(rate, -ref.altitude_rate_ref_m_s + cfg.spin_descent_accel_m_s2 * dt)
        alt_ref = ref.altitude_ref_m - rate * dt
        if alt_ref > -0.3:
            ref.altitude_ref_m, ref.altitude_rate_ref_m_s = alt_ref, -rate
        else:
            ref.altitude_ref_m, ref.altitude_rate_ref_m_s = -0.3, 0.0
        return self.touched_down(t_s, alt, vel_ned_m_s)

    def touched_down(self, t_s: float, alt: float, vel_ned_m_s) -> bool:
        """Low and slow (height ``alt``, velocity sample ``vel_ned_m_s``) for ``touchdown_time_s``: landed."""
        cfg = self.config
        slow = abs(float(vel_ned_m_s[2])) < cfg.touchdown_speed_m_s
        if alt < cfg.touchdown_altitude_m and slow:
            if self._down_since is None:
                self._down_since = t_s
            elif t_s - self._down_since >= cfg.touchdown_time_s:
                self.forced = False
                return True
        else:
            self._down_since = None
        return False
