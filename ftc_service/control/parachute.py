"""What the core does when a failed set cannot be flown: release a parachute or descend as well as possible.

Pure decision (no I/O): the core asks :func:`emergency_response` once per
reconfiguration into an emergency; the daemon and ``ftc simulate`` perform a release
(MAV_CMD_DO_PARACHUTE, or the in-process plant) when the core's output says so.

* ``uncontrollable`` sets (and sets the table does not hold): no allocation holds the
  vehicle level; above ``min_altitude_m`` with a parachute fitted: cut the motors and
  release it. Below it (a canopy would not open in time, and ArduPilot's
  CHUTE_ALT_MIN refuses it too) or without a parachute: the best-effort descent.
* ``equilibrium_only`` sets (a whole coaxial arm lost): the spinning descent where the
  offline table found a spinning equilibrium and the controller flies it; otherwise as
  an uncontrollable set.
* anything else: no release.
"""

from __future__ import annotations

import enum
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["EmergencyResponse", "ParachuteConfig", "emergency_response"]


class ParachuteConfig(BaseModel):
    """``parachute`` block of the core's settings (docs/core.md)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    enabled: bool = Field(default=False, description="the vehicle carries a parachute the service may release")
    min_altitude_m: Annotated[float, Field(ge=0)] = Field(
        default=10.0, description="no release below this height above the take-off point (the vehicle's "
        "CHUTE_ALT_MIN); a best-effort descent instead")


class EmergencyResponse(str, enum.Enum):
    """What to do on entering a failed set that cannot hover normally."""

    RELEASE = "release"      #: cut the motors, release the parachute
    SPIN = "spin"            #: the spinning descent of an equilibrium_only set
    DESCEND = "descend"      #: the best-effort descent


def emergency_response(status: str, spin_available: bool, altitude_m: float,
                       config: ParachuteConfig) -> EmergencyResponse:
    """The response to a failed set of table ``status`` at ``altitude_m`` above the take-off point.

    Parameters
    ----------
    status
        The set's table status (``uncontrollable`` for sets the table does not hold).
    spin_available
        Whether the spinning descent can fly this set (a spinning equilibrium exists
        and the controller is enabled for it).
    altitude_m
        Height above the take-off point (m).
    config
        Whether a parachute is fitted and its minimum altitude.
    """
    if status == "equilibrium_only" and spin_available:
        return EmergencyResponse.SPIN
    if status in ("uncontrollable", "equilibrium_only"):
        if config.enabled and altitude_m >= config.min_altitude_m:
            return EmergencyResponse.RELEASE
    return EmergencyResponse.DESCEND
