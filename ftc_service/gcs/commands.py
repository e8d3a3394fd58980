"""Ground-station commands: COMMAND_LONG, COMMAND_INT and the setpoint messages, checked
and turned into typed requests (:data:`Request`) for :class:`ftc_service.gcs.pilot.Pilot`.

This module checks the arguments only (the vehicle's state is the pilot's business):
a command it does not know is :class:`Unsupported`, an argument that is not a number
MAVLink allows there is :class:`Denied` with the reason (sent as STATUSTEXT next to the
COMMAND_ACK). NaN is honoured where MAVLink gives it a meaning: NAV_TAKEOFF's altitude
(the default take-off altitude, parameter MIS_TAKEOFF_ALT), DO_REPOSITION's speed
(default), latitude, longitude and altitude (unchanged), yaw everywhere (ignored); it is
refused anywhere else, as is an infinite value.

Altitudes: COMMAND_LONG's NAV_TAKEOFF altitude is above home (as ArduPilot and MAVProxy
use it); DO_REPOSITION in COMMAND_LONG and COMMAND_INT in ``MAV_FRAME_GLOBAL(_INT)`` are
above mean sea level; ``MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT)`` is above home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from ftc_service.gcs.modes import GcsMode, ModeError, mode_from_command

__all__ = ["Altitude", "Arm", "ChangeSpeed", "CommandError", "Denied", "Disarm", "GotoGlobal", "GotoLocal",
           "Land", "MissionStart", "Reposition", "Request", "RequestMessage", "ReturnToLaunch",
           "SetMissionCurrent", "SetMode", "Takeoff", "Unsupported", "Velocity", "parse_command",
           "parse_setpoint", "FORCE_MAGIC", "GLOBAL_FRAMES", "RELATIVE_FRAMES"]

M = mavlink
#: param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces it (PX4, ArduPilot).
FORCE_MAGIC = 21196.0
GLOBAL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})


class CommandError(Exception):
    """A command that is not carried out; the message says why."""


class Denied(CommandError):
    """MAV_RESULT_DENIED: a bad argument (here) or a state that forbids it (the pilot)."""


class Unsupported(CommandError):
    """MAV_RESULT_UNSUPPORTED: a command the vehicle does not know."""


@dataclass(frozen=True, slots=True)
class Altitude:
    """An altitude in m, above home (``relative``) or above mean sea level."""

    value_m: float
    relative: bool


@dataclass(frozen=True, slots=True)
class Arm:
    force: bool = False


@dataclass(frozen=True, slots=True)
class Disarm:
    force: bool = False


@dataclass(frozen=True, slots=True)
class Takeoff:
    altitude: Altitude | None  # None: the default (MIS_TAKEOFF_ALT)


@dataclass(frozen=True, slots=True)
class Land:
    pass


@dataclass(frozen=True, slots=True)
class ReturnToLaunch:
    pass


@dataclass(frozen=True, slots=True)
class SetMode:
    mode: GcsMode


@dataclass(frozen=True, slots=True)
class Reposition:
    """Fly to a global point and hold there; None keeps that coordinate of the current target."""

    lat_deg: float | None
    lon_deg: float | None
    altitude: Altitude | None
    speed_m_s: float | None  # None: the cruise speed


@dataclass(frozen=True, slots=True)
class GotoLocal:
    """A position setpoint in the vehicle's local NED frame (m)."""

    north_m: float
    east_m: float
    down_m: float


@dataclass(frozen=True, slots=True)
class GotoGlobal:
    lat_deg: float
    lon_deg: float
    altitude: Altitude


@dataclass(frozen=True, slots=True)
class Velocity:
    """A velocity setpoint, NED m/s."""

    vn_m_s: float
    ve_m_s: float
    vd_m_s: float


@dataclass(frozen=True, slots=True)
class RequestMessage:
    msg_id: int


@dataclass(frozen=True, slots=True)
class SetMissionCurrent:
    seq: int


@dataclass(frozen=True, slots=True)
class MissionStart:
    first: int


@dataclass(frozen=True, slots=True)
class ChangeSpeed:
    speed_m_s: float | None  # None: unchanged


Request = (Arm | Disarm | Takeoff | Land | ReturnToLaunch | SetMode | Reposition | GotoLocal | GotoGlobal
           | Velocity | RequestMessage | SetMissionCurrent | MissionStart | ChangeSpeed)


def _finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise Denied(f"{name} {value} is not a number it can fly")
    return float(value)


def _whole(name: str, value: float, lo: int, hi: int) -> int:
    if not (math.isfinite(value) and value == int(value) and lo <= value <= hi):
        raise Denied(f"{name} {value:g} is not a whole number in [{lo}, {hi}]")
    return int(value)


def _optional(name: str, value: float) -> float | None:
    """NaN: not given (None); infinite: refused."""
    if math.isnan(value):
        return None
    return _finite(name, value)


def _lat_lon(lat: float | None, lon: float | None) -> None:
    if lat is not None and abs(lat) > 90.0:
        raise Denied(f"latitude {lat:g} not in [-90, 90]")
    if lon is not None and abs(lon) > 180.0:
        raise Denied(f"longitude {lon:g} not in [-180, 180]")


def _frame(frame: int | None) -> bool:
    """True if the altitude of a command in ``frame`` is relative to home (None: COMMAND_LONG)."""
    if frame is None or frame in GLOBAL_FRAMES:
        return False
    if frame in RELATIVE_FRAMES:
        return True
    raise Denied(f"frame {frame} not supported (use a global frame)")


def _position_params(msg: mavlink.MAVLink_message) -> tuple[int | None, float | None, float | None, float]:
    """The (frame, x, y, z) of a command: COMMAND_INT's frame and scaled lat/lon (None: INT32_MAX,
    unset), else COMMAND_LONG's param5-7 with no frame."""
    if msg.get_type() == "COMMAND_INT":
        frame: int | None = msg.frame
        x = None if msg.x == 0x7FFFFFFF else msg.x * 1e-7
        y = None if msg.y == 0x7FFFFFFF else msg.y * 1e-7
        return frame, x, y, float(msg.z)
    return None, msg.param5, msg.param6, msg.param7


def _arm(p1: float, p2: float) -> Request:
    """ARM_DISARM: param1 arms (1) or disarms (0); param2 21196 forces it."""
    arm = _whole("arm flag (param1)", p1, 0, 1)
    force = p2 == FORCE_MAGIC
    return Arm(force) if arm else Disarm(force)


def _takeoff(frame: int | None, z: float) -> Request:
    """NAV_TAKEOFF to the altitude ``z`` (NaN: not given); relative to home for COMMAND_LONG, else as its frame says."""
    alt = _optional("take-off altitude", z)
    if alt is None:
        return Takeoff(None)
    return Takeoff(Altitude(alt, True if frame is None else _frame(frame)))


def _set_mode(p1: float, p2: float, p3: float) -> Request:
    """DO_SET_MODE: the mode of (base mode, custom main mode, custom sub mode)."""
    try:
        return SetMode(mode_from_command(p1, p2, p3))
    except ModeError as err:
        raise Denied(str(err)) from None


def _reposition(p1: float, frame: int | None, x: float | None, y: float | None, z: float) -> Request:
    """DO_REPOSITION to (lat, lon, alt) at speed ``p1`` (each NaN or unset: unchanged; speed -1: the default)."""
    speed = _optional("speed", p1)
    if speed is not None and speed < 0:
        speed = None  # -1: the default speed
    lat = _optional("latitude", x) if x is not None else None
    lon = _optional("longitude", y) if y is not None else None
    _lat_lon(lat, lon)
    alt = _optional("altitude", z)
    return Reposition(lat, lon, None if alt is None else Altitude(alt, _frame(frame)), speed)


def _capabilities(p1: float) -> Request:
    """REQUEST_AUTOPILOT_CAPABILITIES (param1 1): AUTOPILOT_VERSION."""
    if p1 != 1:
        raise Denied(f"param1 {p1:g}: 1 requests the capabilities")
    return RequestMessage(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)


def _change_speed(p2: float) -> Request:
    """DO_CHANGE_SPEED to ``p2`` m/s (NaN or negative: None, the default)."""
    speed = _optional("speed", p2)
    return ChangeSpeed(None if speed is None or speed < 0 else speed)


def parse_command(msg: mavlink.MAVLink_message) -> Request:
    """The request of one COMMAND_LONG or COMMAND_INT.

    Raises
    ------
    Denied
        An argument out of range, infinite, or NaN where MAVLink gives NaN no meaning.
    Unsupported
        A command the vehicle does not carry out.
    """
    cmd = msg.command
    p1, p2, p3 = msg.param1, msg.param2, msg.param3
    frame, x, y, z = _position_params(msg)
    if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
        return _arm(p1, p2)
    if cmd == M.MAV_CMD_NAV_TAKEOFF:
        return _takeoff(frame, z)
    if cmd == M.MAV_CMD_NAV_LAND:
        return Land()
    if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return ReturnToLaunch()
    if cmd == M.MAV_CMD_DO_SET_MODE:
        return _set_mode(p1, p2, p3)
    if cmd == M.MAV_CMD_DO_REPOSITION:
        return _reposition(p1, frame, x, y, z)
    if cmd in (M.MAV_CMD_REQUEST_MESSAGE,):
        return RequestMessage(_whole("message id", p1, 0, 0xFFFFFF))
    if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        return _capabilities(p1)
    if cmd == M.MAV_CMD_GET_HOME_POSITION:  # the legacy request (MAVProxy, QGroundControl)
        return RequestMessage(M.MAVLINK_MSG_ID_HOME_POSITION)
    if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
        return SetMissionCurrent(_whole("mission item", p1, 0, 65535))
    if cmd == M.MAV_CMD_MISSION_START:
        return MissionStart(_whole("first item", p1, 0, 65535))
    if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
        return _change_speed(p2)
    raise Unsupported(f"command {cmd} not supported")


def parse_setpoint(msg: mavlink.MAVLink_message) -> GotoLocal | GotoGlobal | Velocity:
    """SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT -> a position or velocity setpoint.

    The type mask picks it: position when x, y, z are used, velocity when only vx, vy, vz
    are (acceleration, yaw and yaw rate are ignored).

    Raises
    ------
    Denied
        A used value not finite, a frame not supported, or a mask using neither.
    """
    mask = msg.type_mask
    pos_used = not mask & (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                           | M.POSITION_TARGET_TYPEMASK_Z_IGNORE)
    vel_used = not mask & (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
                           | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
    frame = msg.coordinate_frame
    if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
        if frame != M.MAV_FRAME_LOCAL_NED:
            raise Denied(f"setpoint frame {frame} not supported (use MAV_FRAME_LOCAL_NED)")
        if pos_used:
            return GotoLocal(_finite("x", msg.x), _finite("y", msg.y), _finite("z", msg.z))
    else:
        relative = _frame(frame)
        if pos_used:
            lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
            _lat_lon(lat, lon)
            return GotoGlobal(lat, lon, Altitude(_finite("altitude", msg.alt), relative))
    if vel_used:
        return Velocity(_finite("vx", msg.vx), _finite("vy", msg.vy), _finite("vz", msg.vz))
    raise Denied("setpoint uses neither position nor velocity")
