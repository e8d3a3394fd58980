"""The ground-station flight modes and their encoding in HEARTBEAT, PX4's convention.

octo-ftc's own modes (:class:`GcsMode`) are what the daemon flies under ground-station
control. Ground stations name a vehicle's mode from HEARTBEAT's ``custom_mode`` only
for flight stacks they know; PX4's encoding is the one both MAVProxy and MAVSDK decode
(``custom_mode = main_mode << 16 | sub_mode << 24``, ``autopilot = MAV_AUTOPILOT_PX4``),
so the daemon reports its modes as the nearest PX4 mode:

=========  ==================  ================  ============  =================
octo-ftc   PX4 main.sub        MAVProxy shows    MAVSDK shows  a GCS may set it
=========  ==================  ================  ============  =================
STANDBY    AUTO.LOITER (4.3)   LOITER            HOLD          (it is HOLD on the ground)
TAKEOFF    AUTO.TAKEOFF (4.2)  TAKEOFF           TAKEOFF       yes (armed, on the ground)
HOLD       AUTO.LOITER (4.3)   LOITER            HOLD          yes
GUIDED     OFFBOARD (6)        OFFBOARD          OFFBOARD      yes (in the air)
MISSION    AUTO.MISSION (4.4)  MISSION           MISSION       yes (a mission is loaded)
LAND       AUTO.LAND (4.6)     LAND              LAND          yes
RTL        AUTO.RTL (4.5)      RTL               RETURN_TO_L.  yes
EMERGENCY  STABILIZED (7)      STABILIZED        STABILIZED    no (the daemon's own)
PARACHUTE  MANUAL (1)          MANUAL            MANUAL        no (the daemon's own)
=========  ==================  ================  ============  =================

STANDBY and HOLD share PX4's code: on the ground (disarmed, or landed) it is STANDBY.
"""

from __future__ import annotations

import enum
import math

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["GcsMode", "PX4_MAIN", "PX4_SUB_AUTO", "encode_px4", "decode_px4", "base_mode", "shown_name",
           "mode_from_command", "ModeError", "SETTABLE_MODES", "MODE_NAMES"]


class GcsMode(enum.Enum):
    """octo-ftc's ground-station modes."""

    STANDBY = "standby"        # on the ground, motors off
    TAKEOFF = "takeoff"        # climbing to the take-off altitude
    HOLD = "hold"              # holding a position
    GUIDED = "guided"          # flying to a setpoint (position or velocity) or a reposition
    MISSION = "mission"        # flying the uploaded mission
    LAND = "land"              # descending to land where it is
    RTL = "rtl"                # back to home, then land
    EMERGENCY = "emergency"    # degraded control or spinning descent (the core's verdict)
    PARACHUTE = "parachute"    # the parachute is released


class ModeError(ValueError):
    """A mode request the vehicle cannot take (unknown code or name, or not settable)."""


#: PX4's main modes (px4_custom_mode.h).
PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
            "STABILIZED": 7, "RATTITUDE": 8}
#: PX4's AUTO sub modes.
PX4_SUB_AUTO = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6,
                "RTGS": 7, "FOLLOW_TARGET": 8, "PRECLAND": 9}

_ENCODING: dict[GcsMode, tuple[int, int]] = {
    GcsMode.STANDBY: (PX4_MAIN["AUTO"], PX4_SUB_AUTO["LOITER"]),
    GcsMode.TAKEOFF: (PX4_MAIN["AUTO"], PX4_SUB_AUTO["TAKEOFF"]),
    GcsMode.HOLD: (PX4_MAIN["AUTO"], PX4_SUB_AUTO["LOITER"]),
    GcsMode.GUIDED: (PX4_MAIN["OFFBOARD"], 0),
    GcsMode.MISSION: (PX4_MAIN["AUTO"], PX4_SUB_AUTO["MISSION"]),
    GcsMode.LAND: (PX4_MAIN["AUTO"], PX4_SUB_AUTO["LAND"]),
    GcsMode.RTL: (PX4_MAIN["AUTO"], PX4_SUB_AUTO["RTL"]),
    GcsMode.EMERGENCY: (PX4_MAIN["STABILIZED"], 0),
    GcsMode.PARACHUTE: (PX4_MAIN["MANUAL"], 0),
}
#: Modes a ground station may ask for.
SETTABLE_MODES = frozenset({GcsMode.TAKEOFF, GcsMode.HOLD, GcsMode.GUIDED, GcsMode.MISSION,
                            GcsMode.LAND, GcsMode.RTL})
#: Names a ground station may use for a mode (octo-ftc's, PX4's, ArduPilot's usual ones).
MODE_NAMES = {
    **{m.name: m for m in GcsMode},
    "LOITER": GcsMode.HOLD, "POSHOLD": GcsMode.HOLD, "BRAKE": GcsMode.HOLD,
    "OFFBOARD": GcsMode.GUIDED, "AUTO": GcsMode.MISSION, "RETURN": GcsMode.RTL,
}
_SHOWN = {GcsMode.STANDBY: "HOLD"}


def encode_px4(mode: GcsMode) -> int:
    """HEARTBEAT ``custom_mode`` of ``mode`` in PX4's layout."""
    main, sub = _ENCODING[mode]
    return (main << 16) | (sub << 24)


def base_mode(mode: GcsMode, armed: bool) -> int:
    """HEARTBEAT ``base_mode``: custom mode enabled, the armed flag, and the flags PX4 sets
    for the mode's family (auto modes: AUTO, GUIDED, STABILIZE; offboard likewise)."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    main = _ENCODING[mode][0]
    if main in (PX4_MAIN["AUTO"], PX4_MAIN["OFFBOARD"]):
        flags |= (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                  | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
    elif main == PX4_MAIN["STABILIZED"]:
        flags |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    else:
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def decode_px4(main: int, sub: int) -> GcsMode:
    """The octo-ftc mode a PX4 (main, sub) pair asks for.

    Raises
    ------
    ModeError
        No octo-ftc mode has that code (MANUAL, POSCTL, ... are not flown here).
    """
    for mode in (GcsMode.TAKEOFF, GcsMode.HOLD, GcsMode.GUIDED, GcsMode.MISSION,
                 GcsMode.LAND, GcsMode.RTL):
        m_main, m_sub = _ENCODING[mode]
        if main == m_main and (sub == m_sub or (m_sub == 0 and sub == 0)):
            return mode
    names = {v: k for k, v in PX4_MAIN.items()}
    subs = {v: k for k, v in PX4_SUB_AUTO.items()}
    shown = names.get(main, str(main)) + (f".{subs.get(sub, sub)}" if main == PX4_MAIN["AUTO"] else "")
    raise ModeError(f"mode {shown} not flown here")


def mode_from_command(base: float, main: float, sub: float) -> GcsMode:
    """The mode of MAV_CMD_DO_SET_MODE (param1 base mode, param2 custom main mode, param3
    custom sub mode, PX4's layout) or of SET_MODE's ``custom_mode``.

    Raises
    ------
    ModeError
        A code that is not a whole number, no custom mode flag, or no such mode.
    """
    values = (base, main, sub)
    if not all(math.isfinite(v) and v == int(v) and 0 <= v < 2 ** 32 for v in values):
        raise ModeError(f"mode {main:g}.{sub:g}: not a mode code")
    if not int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        raise ModeError("mode without the custom mode flag: use PX4 mode codes")
    return decode_px4(int(main), int(sub))


def shown_name(mode: GcsMode) -> str:
    """The name MAVSDK shows for ``mode`` (documentation and STATUSTEXT)."""
    return _SHOWN.get(mode, mode.name)
