"""The settings every detector shares: the shared half of the core's configuration.

:class:`~ftc_service.control.core.CoreConfig` is these fields, then each registered
detector's own section, then the parachute's. Builders and
:func:`~ftc_service.control.parts.build_parts` see only this half, so the registry and
the parts need nothing of the core (which imports them).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ftc_service.control.flight.settings import ControllerConfig
from ftc_service.control.isolation import EscConfig, IsolationConfig
from ftc_service.control.observer import ObserverConfig

__all__ = ["CoreSettings", "RELEASE_TILT_MARGIN_DEG"]

#: With a parachute fitted, the loss-of-control tilt must lie this far above the tilt the
#: controller itself may command (``controller.max_tilt_deg``), so that no flown manoeuvre
#: and its overshoot releases the parachute.
RELEASE_TILT_MARGIN_DEG = 15.0


class CoreSettings(BaseModel):
    """The fields of :class:`~ftc_service.control.core.CoreConfig` that every detector shares
    (what a detector's builder and :func:`~ftc_service.control.parts.build_parts` read)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    control_period_s: Annotated[float, Field(ge=1e-4, le=0.1)] = Field(
        0.005, description="nominal control period (s), 0.1 ms to 100 ms; the first step and the yaw window use it")
    allocator: Literal["table", "qp"] = Field("table", description="runtime allocator of mixers.allocators")
    use_esc: bool = Field(True, description="use ESC rpm telemetry as a second isolation channel")
    observer: ObserverConfig = ObserverConfig()
    isolation: IsolationConfig = IsolationConfig()
    esc: EscConfig = EscConfig()
    controller: ControllerConfig = ControllerConfig()
    partner_relief: bool = Field(
        True, description="a failed rotor's live coaxial partner carries less, by the null space of B "
        "(ftc_service.control.partner_relief); false: the table's minimum-energy commands")
    partner_relief_fraction: Annotated[float, Field(ge=0.0, le=2.0)] = Field(
        0.6, description="... at most this fraction of the nominal hover thrust, as far as the rotors' bounds allow")

    @model_validator(mode="after")
    def _release_tilt_above_the_commanded_tilt(self) -> "CoreSettings":
        chute = getattr(self, "parachute", None)    # CoreConfig's section (control.parachute)
        if chute is None or not chute.enabled:
            return self
        lowest = self.controller.max_tilt_deg + RELEASE_TILT_MARGIN_DEG
        if chute.loss_of_control_tilt_deg < lowest:
            raise ValueError(f"parachute.loss_of_control_tilt_deg ({chute.loss_of_control_tilt_deg:g}) must be at least "
                             f"controller.max_tilt_deg + {RELEASE_TILT_MARGIN_DEG:g} = {lowest:g} deg with the "
                             "parachute enabled: a commanded tilt would release it")
        return self
