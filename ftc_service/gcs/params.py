"""The daemon's own parameters over the MAVLink parameter protocol.

The parameters: the ground-station flight limits (:class:`GcsFlightSettings`, the
``[gcs_flight]`` block of the settings file, under PX4's parameter names where PX4 has
one, so MAVSDK's ``set_takeoff_altitude`` and a ground station's geofence page work;
they may change in flight), the telemetry timeout, and the detector's thresholds and
timing (on the ground only, :mod:`ftc_service.gcs.setup`). Every settable parameter has
a range (:class:`ftc_link.params.Param`'s ``low``, ``high``; docs/daemon.md,
"Parameters", gives each one's and why): a value outside it is refused with the range
named (:func:`set_checked`), and the current value is sent back, as the parameter
protocol expects. A value travels as float32, so a bound is met within float32 rounding
(0.01 arrives as 0.0099999998) and such a value is taken as the bound itself. Inside the
range, a value is validated exactly as the settings file validates it (the same pydantic
models, :func:`config_param`), whose constraints the range lies within
(:func:`field_bounds`).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ftc_link.params import PARAM_TYPE_INT32, PARAM_TYPE_REAL32, Param, ParamTable

__all__ = ["GcsFlightSettings", "ParamError", "config_param", "field_bounds", "float32", "in_range",
           "range_text", "set_checked", "validated_update"]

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


def float32(value: float) -> float:
    """``value`` rounded to the nearest float32 (as PARAM_SET carries it); beyond float32's
    range: +-inf."""
    try:
        return float(struct.unpack("<f", struct.pack("<f", value))[0])
    except OverflowError:
        return math.copysign(math.inf, value)


def in_range(value: float, low: float | None, high: float | None) -> float | None:
    """``value`` if it lies in ``[low, high]``; a bound itself if ``value`` is that bound as
    float32 carries it (rounded either way: float32 0.1 is 0.10000000149); ``None`` if it
    lies outside by more."""
    f = float32(value)
    for bound in (low, high):
        if bound is not None and f == float32(bound):
            return bound
    if (low is not None and value < low) or (high is not None and value > high):
        return None
    return value


def range_text(p: Param) -> str:
    """``[low, high]`` of ``p`` for a message (``-inf``/``inf`` for an open side)."""
    lo = "-inf" if p.low is None else f"{p.low:g}"
    hi = "inf" if p.high is None else f"{p.high:g}"
    return f"[{lo}, {hi}]"


def set_checked(table: ParamTable, name: str, value: float) -> Param:
    """Set one parameter of ``table`` to ``value``, or to its bound if ``value`` misses it
    by float32 rounding only (:func:`in_range`).

    Raises
    ------
    ParamError
        Unknown, read-only, not finite, outside its range (the message names it), not a
        whole number for an INT32, or invalid (the setter's own :class:`ParamError`, e.g.
        not while flying).
    """
    i = table.index(name)
    if i is None:
        raise ParamError(f"unknown parameter {name}")
    p = table.at(i)
    assert p is not None
    if p.set is None:
        raise ParamError(f"{name} is read-only")
    if not math.isfinite(value):
        raise ParamError(f"{name} needs a finite value, range {range_text(p)}")
    checked = in_range(float(value), p.low, p.high)
    if checked is None:
        raise ParamError(f"{name} {value:g} refused: range {range_text(p)}")
    p.set(checked)
    return p


def field_bounds(model: type[BaseModel], field: str) -> tuple[float | None, float | None]:
    """The closed bounds ``(low, high)`` the pydantic ``model`` puts on ``field`` (``name``
    or ``name[i]``: an element of a tuple field), ``None`` where it sets none; an open
    bound (``gt``, ``lt``) is returned as ``None`` too (a parameter's range must then
    give a closed one inside it)."""
    base, _, idx = field.partition("[")
    info = model.model_fields[base]
    metadata = list(info.metadata)
    if idx:
        args = getattr(info.annotation, "__args__", ())
        i = int(idx.rstrip("]").split(",")[0])
        element = args[i] if i < len(args) else None
        metadata = list(getattr(element, "__metadata__", ()))
        for m in list(metadata):
            metadata += getattr(m, "metadata", [])
    low = high = None
    for m in metadata:
        ge, le = getattr(m, "ge", None), getattr(m, "le", None)   # annotated_types.Ge / Le
        if ge is not None:
            low = float(ge)
        if le is not None:
            high = float(le)
    return low, high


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
                 put_model: Callable[[BaseModel], None], field: str, *, integer: bool = False,
                 limits: tuple[float, float] | None = None) -> Param:
    """A parameter bound to one field of a pydantic model held somewhere else: reading
    takes the field from ``get_model()``, setting validates a copy and hands it to
    ``put_model``. Its range is ``limits`` (which must lie within the field's own
    constraints) or, without, the field's closed bounds (:func:`field_bounds`).

    Raises
    ------
    ValueError
        ``limits`` outside the field's constraints, or no closed range at all.
    """
    base, _, idx = field.partition("[")
    model = type(get_model())
    f_low, f_high = field_bounds(model, field)
    low, high = limits if limits is not None else (f_low, f_high)
    if low is None or high is None or not low <= high:
        raise ValueError(f"parameter {name} ({model.__name__}.{field}) needs a closed range")
    if (f_low is not None and low < f_low) or (f_high is not None and high > f_high):
        raise ValueError(f"parameter {name}: range [{low:g}, {high:g}] outside {model.__name__}.{field}'s "
                         f"[{f_low}, {f_high}]")

    def get() -> float:
        value = getattr(get_model(), base)
        if idx:
            value = value[int(idx.rstrip("]").split(",")[0])]
        return float(value)

    def set_(value: float) -> None:
        if integer and value != int(value):
            raise ParamError(f"{base}: needs a whole number")
        put_model(validated_update(get_model(), field, int(value) if integer else value))

    return Param(name, get, set_, doc, PARAM_TYPE_INT32 if integer else PARAM_TYPE_REAL32, low, high)
