"""The daemon's settings and what it needs of the control core.

:class:`DaemonOptions` are the link and reporting part of
:class:`ftc_service.runtime.config.DaemonSettings`; :class:`Tuning` holds the core and the
options the parts of a run share, so a parameter set in flight (``FTC_TEL_TMO``) reaches
every part that reads it. :class:`Core` is the control core as the daemon sees it.
"""

from __future__ import annotations

__all__ = ["Core", "DaemonOptions", "Tuning"]

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from ftc_service.control.telemetry import AttitudeSample, EscSample, PositionSample
from ftc_service.gcs.params import GcsFlightSettings

if TYPE_CHECKING:  # the core's parts, for the checker (the daemon is handed a built core)
    from ftc_service.control.controller import FlightController, FlightPlan
    from ftc_service.control.detectors.base import Detector


class Core(Protocol):
    """What the daemon needs of :class:`ftc_service.control.core.FlightCore`."""

    airframe: Any
    table: Any
    detector: Detector
    plan: FlightPlan | None
    controller: FlightController
    supervisor: Any

    @property
    def failed(self) -> tuple[int, ...]: ...
    @property
    def position(self) -> PositionSample | None: ...

    def on_attitude(self, sample: AttitudeSample) -> None: ...
    def on_position(self, sample: PositionSample) -> None: ...
    def on_esc(self, sample: EscSample) -> None: ...
    def step(self, t_s: float) -> Any: ...
    def resume(self, t_s: float) -> None: ...
    def rebaseline(self, t_s: float) -> None: ...
    def flight_key(self) -> tuple[Any, ...]: ...
    def flight_state(self) -> dict[str, Any]: ...
    def restore_flight(self, state: dict[str, Any], t_s: float) -> None: ...
    def restore_failed(self, state: dict[str, Any], t_s: float) -> None: ...


# 17 fields: the frozen settings the daemon's parts read (ids, periods, timeouts, rates), not state.
@dataclass(frozen=True, slots=True)
class DaemonOptions:
    """The daemon's own settings (the link and reporting part of ``DaemonSettings``)."""

    control_period_s: float = 0.005
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    vehicle_system_id: int = 1
    vehicle_component_id: int = 1
    telemetry_timeout_s: float = 0.5
    heartbeat_period_s: float = 1.0
    residual_report_hz: float = 5.0
    stop_at_s: float | None = None
    clock_jump_tolerance_s: float = 0.1
    clock_reboot_samples: int = 10
    gcs_profile: str = "lan"
    gcs_allow_inject: bool = False
    resume_window_s: float = 5.0
    allow_degraded_takeoff: bool = False
    fencing: bool = False
    standby: bool = False
    takeover_s: float = 0.2
    control: str = "plan"
    gcs_identity: str = "autopilot"
    gcs_flight: GcsFlightSettings = field(default_factory=GcsFlightSettings)

    @classmethod
    def from_settings(cls, settings: Any) -> "DaemonOptions":
        """Pick the fields from a :class:`ftc_service.runtime.config.DaemonSettings`."""
        return cls(control_period_s=settings.core.control_period_s,
                   system_id=settings.system_id, component_id=settings.component_id,
                   vehicle_system_id=settings.vehicle_system_id,
                   vehicle_component_id=settings.vehicle_component_id,
                   telemetry_timeout_s=settings.telemetry_timeout_s,
                   heartbeat_period_s=settings.heartbeat_period_s,
                   residual_report_hz=settings.residual_report_hz,
                   stop_at_s=settings.stop_at_s,
                   clock_jump_tolerance_s=settings.clock_jump_tolerance_s,
                   clock_reboot_samples=settings.clock_reboot_samples,
                   gcs_profile=settings.gcs_profile, gcs_allow_inject=settings.gcs_allow_inject,
                   resume_window_s=settings.resume_window_s,
                   allow_degraded_takeoff=settings.allow_degraded_takeoff,
                   fencing=settings.fencing or settings.standby, standby=settings.standby,
                   takeover_s=settings.takeover_s, control=settings.control,
                   gcs_identity=settings.gcs_identity, gcs_flight=settings.gcs_flight)


@dataclass
class Tuning:
    """The core and the live options of one run, shared by its parts (and the GCS
    parameter table's :class:`ftc_service.gcs.setup.Tunable`): the table replaces
    ``options`` when a parameter is set, every part reads the new value."""

    core: Core
    options: DaemonOptions
