"""The core's modes, one enum per meaning.

Three things used to share the string ``"yaw_sacrificed"``: a table status
(:class:`mixers.table.TableStatus`), a control mode (:class:`ControlMode`: how the
controller treats yaw and how the allocator is chosen) and a flight mode
(:class:`FlightMode`: what the core reports, the flight phase refined by the control
mode). Each is its own enum now. All are string-valued (``StrEnum``): events.jsonl,
summary.json, the journal and STATUSTEXT keep the same values, and code that compares
with the plain strings keeps working.
"""

from __future__ import annotations

from enum import StrEnum

from mixers.table import TableStatus

__all__ = ["CONTROL_MODE_OF_STATUS", "ControlMode", "FlightMode", "FlightPhase", "TableStatus",
           "control_mode_of"]


class FlightPhase(StrEnum):
    """The flight plan's phase (:class:`ftc_service.control.controller.FlightController`)."""

    GROUND = "ground"      # motors off, waiting for the take-off time
    TAKEOFF = "takeoff"    # climbing to the plan altitude
    HOVER = "hover"        # holding the plan altitude and position
    LANDING = "landing"    # descending (also the emergency descent)
    LANDED = "landed"      # down, motors off
    PARACHUTE = "parachute"  # motors cut in the air, the parachute released


class ControlMode(StrEnum):
    """How the core controls the vehicle with the failed set it knows."""

    FULL = "full"                      # thrust, roll, pitch and yaw
    YAW_SACRIFICED = "yaw_sacrificed"  # yaw only damped: the remaining rotors cannot hold it
    EMERGENCY = "emergency"            # best-effort allocation, descending


class FlightMode(StrEnum):
    """The mode the core reports (``CoreOutput.mode``, event ``mode_changed``)."""

    GROUND = "ground"
    TAKEOFF = "takeoff"
    HOVER = "hover"
    LANDING = "landing"
    LANDED = "landed"
    YAW_SACRIFICED = "yaw_sacrificed"  # hovering in ControlMode.YAW_SACRIFICED
    EMERGENCY = "emergency"            # any airborne phase in ControlMode.EMERGENCY (also the spinning descent)
    PARACHUTE = "parachute"            # motors cut, the parachute released


#: The control mode a table status gives; a status not listed flies in an emergency.
CONTROL_MODE_OF_STATUS = {TableStatus.CONTROLLABLE: ControlMode.FULL,
                          TableStatus.YAW_SACRIFICED: ControlMode.YAW_SACRIFICED}


def control_mode_of(status: TableStatus) -> ControlMode:
    """The control mode of a fault set of table status ``status``."""
    return CONTROL_MODE_OF_STATUS.get(status, ControlMode.EMERGENCY)
