"""The daemon's own parameters over the MAVLink parameter protocol.

Only settings that are safe to change in flight are parameters: the ground-station
flight limits (:class:`GcsFlightSettings`, the ``[gcs_flight]`` block of the settings
file, under PX4's parameter names where PX4 has one, so MAVSDK's ``set_takeoff_altitude``
and a ground station's geofence page work), the telemetry timeout, and the isolation
thresholds and hold-off. A value is validated exactly as the settings file validates it
(the same pydantic models): an invalid one is refused with the reason, and the current
value is sent back, as the parameter protocol expects.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ftc_link.params import PARAM_TYPE_INT32, PARAM_TYPE_REAL32, Param, ParamTable

__all__ = ["GcsFlightSettings", "ParamError", "config_param", "set_checked", "validated_update"]

Pos = Annotated[float, Field(gt=0)]


class GcsFlightSettings(BaseModel):
    """Limits of flight under ground-station control (``[gcs_flight]``; also parameters)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    takeoff_altitude_m: Annotated[float, Field(ge=0.5, le=100.0)] = Field(
        2.5, description="take-off altitude when NAV_TAKEOFF gives none (NaN), parameter MIS_TAKEOFF_ALT")
    cruise_speed_m_s: Annotated[float, Field(ge=0.1, le=10.0)] = Field(
        3.0, description="horizontal speed of go-to, missions and RTL when none is given, MPC_XY_CRUISE")
    max_speed_m_s: Annotated[float, Field(ge=0.1, le=15.0)] = Field(
        5.0, description="the fastest horizontal speed a command may ask for, MPC_XY_VEL_MAX")
    geofence_radius_m: Annotated[float, Field(ge=1.0, le=10000.0)] = Field(
        100.0, description="no target further than this from home (horizontal), GF_MAX_HOR_DIST")
    geofence_altitude_m: Annotated[float, Field(ge=1.0, le=1000.0)] = Field(
        50.0, description="no target higher than this above home, GF_MAX_VER_DIST")
    rtl_altitude_m: Annotated[float, Field(ge=0.5, le=100.0)] = Field(
        5.0, description="RTL climbs to at least this above home before going back, RTL_RETURN_ALT")
    loiter_default_s: Annotated[float, Field(ge=0.0, le=3600.0)] = Field(
        0.0, description="hold time of a mission waypoint whose param1 is NaN")


class ParamError(ValueError):
    """A PARAM_SET refused; the message says why."""


def set_checked(table: ParamTable, name: str, value: float) -> Param:
    """Set one parameter of ``table``.

    Raises
    ------
    ParamError
        Unknown, read-only, not finite, not a whole number for an INT32, or invalid (the
        setter's own :class:`ParamError`).
    """
    i = table.index(name)
    if i is None:
        raise ParamError(f"unknown parameter {name}")
    p = table.at(i)
    assert p is not None
    if p.set is None:
        raise ParamError(f"{name} is read-only")
    if not math.isfinite(value):
        raise ParamError(f"{name} needs a finite value")
    p.set(float(value))
    return p


def validated_update(model: BaseModel, field: str, value: Any) -> BaseModel:
    """A copy of the pydantic ``model`` with ``field = value``, validated as the settings
    file is; a tuple field's value replaces every entry of ``field`` named ``name[i]``.

    Raises
    ------
    ParamError
        The value breaks the field's constraints (the message names field and problem).
    """
    data = model.model_dump()
    name, _, idx = field.partition("[")
    if idx:
        seq = list(data[name])
        for i in (int(j) for j in idx.rstrip("]").split(",")):
            seq[i] = value
        data[name] = tuple(seq)
    else:
        data[name] = value
    try:
        return type(model).model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        raise ParamError(f"{name}: {first['msg']}") from None


def config_param(name: str, doc: str, get_model: Callable[[], BaseModel],
                 put_model: Callable[[BaseModel], None], field: str, *, integer: bool = False) -> Param:
    """A parameter bound to one field of a pydantic model held somewhere else: reading
    takes the field from ``get_model()``, setting validates a copy and hands it to
    ``put_model``."""
    base, _, idx = field.partition("[")

    def get() -> float:
        value = getattr(get_model(), base)
        if idx:
            value = value[int(idx.rstrip("]").split(",")[0])]
        return float(value)

    def set_(value: float) -> None:
        if integer and value != int(value):
            raise ParamError(f"{base}: needs a whole number")
        put_model(validated_update(get_model(), field, int(value) if integer else value))

    return Param(name, get, set_, doc, PARAM_TYPE_INT32 if integer else PARAM_TYPE_REAL32)
