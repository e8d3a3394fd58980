"""Progress through the scripted :class:`~ftc_service.control.flight.settings.FlightPlan`.

The controller flies the plan with its own guidance commands (take-off, a ``goto`` per
waypoint, ``land``); :class:`ScriptedPlan` says when each is due.
"""

from __future__ import annotations

from typing import Literal

from ftc_service.control.flight.settings import FlightPlan, Waypoint

__all__ = ["ScriptedPlan"]


class ScriptedPlan:
    """The plan flown (``None``: commands only), the next waypoint, and since when the last target is reached."""

    def __init__(self, plan: FlightPlan | None) -> None:
        self.plan = plan
        self.next_index = 0           # index of the next waypoint
        self.done = False
        self.reached_since: float | None = None

    def set(self, plan: FlightPlan | None) -> None:
        """Fly ``plan`` from its start (``None``: no plan)."""
        self.plan = plan
        self.next_index = 0
        self.done = plan is None

    def takeoff_due(self, t_s: float) -> bool:
        """On the ground: does the plan take off at ``t_s``?"""
        plan = self.plan
        return (plan is not None and not self.done and t_s >= plan.takeoff_s
                and (plan.land_s is None or t_s < plan.land_s))

    def landing_due(self, t_s: float) -> bool:
        """Airborne: has the plan's landing time come?"""
        plan = self.plan
        return plan is not None and not self.done and plan.land_s is not None and t_s >= plan.land_s

    def waiting(self) -> bool:
        """Nothing of the plan to fly now: none, done, or every waypoint flown and the landing time to wait for."""
        plan = self.plan
        return plan is None or self.done or (plan.land_s is not None and self.next_index >= len(plan.waypoints))

    def due(self, t_s: float) -> Waypoint | Literal["land"] | None:
        """The target is reached at ``t_s``: the next waypoint once the last one's ``hold_s`` is
        over, ``"land"`` after the last one (a plan without ``land_s``), else None."""
        plan = self.plan
        assert plan is not None
        if self.reached_since is None:
            self.reached_since = t_s
        if self.next_index > 0 and t_s - self.reached_since < plan.waypoints[self.next_index - 1].hold_s:
            return None
        if self.next_index < len(plan.waypoints):
            wp = plan.waypoints[self.next_index]
            self.next_index += 1
            return wp
        return "land" if plan.land_s is None else None
