"""The flight controller's settings: the scripted flight plan (:class:`FlightPlan` of
:class:`Waypoint`), the bounds a plan or a command may ask for, and the gains and limits
(:class:`ControllerConfig`)."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["DEFAULT_LAND_S", "MAX_ALTITUDE_M", "MAX_RANGE_M", "MAX_SPEED_M_S", "ControllerConfig", "FlightPlan",
           "Waypoint"]

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]


#: Bounds of what a plan or a command may ask for (plan frame).
MAX_ALTITUDE_M = 50.0
MAX_SPEED_M_S = 5.0
MAX_RANGE_M = 1000.0
#: ``land_s`` of a plan without waypoints that does not give one (the paper's experiment).
DEFAULT_LAND_S = 68.0


class Waypoint(BaseModel):
    """One point of a flight plan: north/east of the take-off point, altitude above it (m)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    north_m: Annotated[float, Field(ge=-MAX_RANGE_M, le=MAX_RANGE_M)] = 0.0
    east_m: Annotated[float, Field(ge=-MAX_RANGE_M, le=MAX_RANGE_M)] = 0.0
    alt_m: Annotated[float, Field(gt=0, le=MAX_ALTITUDE_M)]
    speed_m_s: Annotated[float, Field(gt=0, le=MAX_SPEED_M_S)] = 3.0
    hold_s: NonNeg = 0.0


def _no_waypoints() -> list[Waypoint]:
    """A new empty list. A Python function, not the builtin ``list``: pydantic reads a
    default factory's signature, and a builtin's text signature costs the daemon's start
    the compilation of ``tokenize``'s expressions (3 ms)."""
    return []


class FlightPlan(BaseModel):
    """The scripted flight: take off at ``takeoff_s`` to ``altitude_m``, fly ``waypoints``, land.

    Altitudes are above the take-off point. ``land_s`` (optional) starts the landing
    at that time wherever the vehicle is; without it the vehicle lands after the last
    waypoint (after its ``hold_s``). A plan without waypoints needs a landing time:
    its ``land_s`` defaults to 68 s (the paper's experiment).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    takeoff_s: NonNeg = 15.0
    altitude_m: Annotated[float, Field(gt=0, le=MAX_ALTITUDE_M)] = 1.0
    land_s: Pos | None = None
    waypoints: list[Waypoint] = Field(default_factory=_no_waypoints)   # a list: the journal's JSON compares equal

    @model_validator(mode="after")
    def _order(self) -> "FlightPlan":
        if self.land_s is None and not self.waypoints:
            object.__setattr__(self, "land_s", DEFAULT_LAND_S)
        if self.land_s is not None and self.land_s <= self.takeoff_s:
            raise ValueError(f"land_s ({self.land_s}) must come after takeoff_s ({self.takeoff_s})")
        return self


# Settings, not state: one validated field per documented tunable of the controller's loops,
# guidance and descents (docs/core.md), hence more than 15 fields.
class ControllerConfig(BaseModel):
    """Gains and limits of the flight controller (per axis tuples are x/roll, y/pitch, z/yaw)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    attitude_kp: tuple[Pos, Pos, Pos] = Field(default=(100.0, 100.0, 16.0), description="rad/s^2 per rad")
    attitude_kd: tuple[Pos, Pos, Pos] = Field(default=(18.0, 18.0, 8.0), description="rad/s^2 per rad/s")
    yaw_damping_degraded: NonNeg = Field(
        default=4.0, description="yaw-rate damping request (rad/s^2 per rad/s) in yaw_sacrificed and emergency control")
    position_kp: tuple[NonNeg, NonNeg, NonNeg] = Field(default=(2.0, 2.0, 6.0), description="m/s^2 per m")
    position_kd: tuple[NonNeg, NonNeg, NonNeg] = Field(default=(2.6, 2.6, 4.5), description="m/s^2 per m/s")
    position_ki: tuple[NonNeg, NonNeg, NonNeg] = Field(default=(0.3, 0.3, 1.5), description="m/s^2 per m s")
    integral_limit_m_s2: tuple[NonNeg, NonNeg, NonNeg] = Field(
        default=(1.0, 1.0, 2.5), description="bound of each integrator's acceleration")
    max_tilt_deg: Annotated[float, Field(gt=0, lt=80)] = 20.0
    max_vertical_accel_m_s2: Pos = 4.0
    climb_rate_m_s: Pos = 0.5
    climb_blend_s: Pos = Field(default=0.5, description="time constant of the approach to the plan altitude")
    descent_rate_m_s: Pos = 0.4
    emergency_descent_rate_m_s: Pos = 0.6
    max_spin_rate_rad_s: Pos = Field(
        default=6.0,
        description="in yaw_sacrificed control, a yaw rate beyond this starts a landing at the emergency rate")
    hover_tolerance_m: Pos = Field(default=0.1, description="take-off ends within this of the plan altitude")
    touchdown_altitude_m: Pos = Field(default=0.08, description="below this height (and slow) the vehicle is down")
    touchdown_speed_m_s: Pos = 0.2
    touchdown_time_s: Pos = Field(default=0.5, description="... for this long: landed, motors off")
    integrate_above_m: NonNeg = Field(default=0.1, description="integrators run only above this height")
    fast_above_m: Pos = Field(
        default=3.0,
        description="climbs and normal landings run at climb_rate_m_s / descent_rate_m_s below this height, "
        "faster above it (the rate grows by 0.5 m/s per m up to the fast rates)")
    climb_fast_rate_m_s: Pos = Field(default=2.0, description="take-off climb rate high up (m/s)")
    descent_fast_rate_m_s: Pos = Field(default=1.5, description="normal landing descent rate high up (m/s)")
    max_speed_m_s: Annotated[float, Field(gt=0, le=MAX_SPEED_M_S)] = Field(
        default=MAX_SPEED_M_S, description="fastest leg or velocity command accepted (m/s)")
    max_climb_rate_m_s: Pos = Field(default=2.0, description="vertical part of a leg or velocity command, up (m/s)")
    max_descent_rate_m_s: Pos = Field(default=1.5, description="vertical part of a leg or velocity command, down (m/s)")
    guidance_accel_m_s2: Pos = Field(default=1.5, description="acceleration of the guidance references (legs, stops)")
    waypoint_radius_m: Pos = Field(default=0.5, description="a target is reached within this distance ...")
    reach_speed_m_s: Pos = Field(default=0.3, description="... and below this speed")
    min_guided_altitude_m: Pos = Field(default=0.5, description="velocity commands do not take the reference lower")
    spin_axis_gain_rad_s: Pos = Field(
        default=4.0, description="spinning descent: rate asked per rad of error of the spin axis (reduced attitude)")
    spin_rate_gain: Pos = Field(default=18.0, description="spinning descent: rad/s^2 per rad/s across the spin axis")
    spin_spinup_gain: Pos = Field(default=3.0, description="spinning descent: rad/s^2 per rad/s along the spin axis")
    spin_descent_rate_m_s: Pos = Field(default=1.0, description="spinning descent rate (m/s)")
    spin_max_axis_tilt_deg: Annotated[float, Field(gt=0, lt=45)] = Field(
        default=8.0, description="spinning descent: the position loop tilts the spin axis at most this much")
    spin_descent: bool = Field(default=True, description="fly the spinning descent where mixers.spin finds one")
    spin_descent_accel_m_s2: Pos = Field(default=0.5, description="the spinning descent's rate builds up at this")
    spinup_thrust_fraction: Annotated[float, Field(gt=0, le=1)] = Field(
        default=0.65, description="spinning descent, for spinup_time_s: at most this fraction of the weight "
        "(the pairs' upper/lower split, hence the spin-up torque, is largest at low thrust)")
    spinup_time_s: NonNeg = Field(default=1.0, description="spinning descent: how long the spin-up thrust holds")
    spin_min_altitude_m: NonNeg = Field(
        default=3.0, description="no spinning descent below this height (the best-effort descent instead)")
    spinup_full_above_m: NonNeg = Field(
        default=8.0, description="the spin-up thrust is spinup_thrust_fraction above this height, growing to the "
        "full weight at spin_min_altitude_m")
    spin_max_thrust_fraction: Annotated[float, Field(gt=0)] = Field(
        default=1.3, description="spinning descent: at most this multiple of the weight (torque margin)")
