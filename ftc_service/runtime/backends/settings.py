"""The ``[ardupilot]`` settings of ``ftc run`` (docs/daemon.md, "Autopilot backend").

A pydantic model, so the daemon's TOML file, ``FTC_ARDUPILOT__*`` variables and defaults
validate like every other setting; :meth:`ArdupilotSettings.options` hands the backend its
frozen :class:`ftc_service.runtime.backends.ardupilot.ArdupilotOptions`.
"""

from __future__ import annotations

__all__ = ["ArdupilotSettings", "checked_endpoint"]

from typing import TYPE_CHECKING

from pydantic import BaseModel, ConfigDict, Field, field_validator

from ftc_link.endpoint import parse_endpoint
from ftc_link.errors import LinkConfigError

if TYPE_CHECKING:
    from ftc_service.runtime.backends.ardupilot import ArdupilotOptions


def checked_endpoint(value: str | None) -> str | None:
    """``value`` if it is None or an endpoint string ``parse_endpoint`` takes; else ValueError
    with its message (the validator of every endpoint setting)."""
    if value is not None:
        try:
            parse_endpoint(value)
        except LinkConfigError as err:
            raise ValueError(str(err)) from None
    return value


class ArdupilotSettings(BaseModel):
    """The ArduPilot backend's rates, retry bounds, start-check timeouts and parachute use."""

    model_config = ConfigDict(extra="forbid", validate_default=True, allow_inf_nan=False)

    attitude_hz: float = Field(200.0, gt=0.0, le=400.0, description="ATTITUDE rate asked for (Hz); copter "
                               "sends at most every 3 ms (about 333 Hz)")
    servo_hz: float = Field(200.0, gt=0.0, le=400.0, description="SERVO_OUTPUT_RAW rate asked for (Hz)")
    position_hz: float = Field(50.0, gt=0.0, le=400.0, description="LOCAL_POSITION_NED rate asked for (Hz)")
    esc_hz: float = Field(100.0, ge=0.0, le=400.0,
                          description="ESC_TELEMETRY_1_TO_4 / 5_TO_8 rate asked for (Hz; 0: not asked)")
    retry_s: float = Field(0.02, ge=0.005, le=1.0, description="vehicle time between mixer requests (s)")
    max_tries: int = Field(5, ge=1, le=100, description="mixer requests before mixer_unconfirmed")
    vehicle_wait_s: float = Field(60.0, gt=0.0, le=3600.0, description="wall time for the autopilot's first "
                                  "message at start (s): a companion often boots before its autopilot")
    param_timeout_s: float = Field(3.0, gt=0.0, le=60.0, description="wall time for the parameters at start, "
                                   "from the autopilot's first message (s)")
    heartbeat_wait_s: float = Field(3.0, gt=0.0, le=60.0,
                                    description="wall time for the mixer script's FTC_MIX / FTC_HASH at start (s)")
    script_hash: int | None = Field(None, ge=0, lt=2 ** 24, description="the FTC_HASH the installed export must "
                                    "announce (first 6 hex digits of its table hash); unset: any, logged")
    esc_telemetry_link: str | None = Field(None, description="a second MAVLink link whose ESC_TELEMETRY_1_TO_4 / "
                                           "5_TO_8 (ArduPilot ESC numbering) give rpm, e.g. the physics process's "
                                           "port udpout:127.0.0.1:14560; unset: rpm only if ArduPilot sends it")
    parachute: bool = Field(True, description="release the parachute (CHUTE_ENABLED 1, above CHUTE_ALT_MIN) on a "
                            "set the mixer cannot fly; false: always the best flyable subset and LAND")

    @field_validator("esc_telemetry_link")
    @classmethod
    def _endpoint(cls, value: str | None) -> str | None:
        return checked_endpoint(value)

    def options(self) -> ArdupilotOptions:
        """The backend's frozen options."""
        from ftc_service.runtime.backends.ardupilot import ArdupilotOptions

        return ArdupilotOptions(self.attitude_hz, self.servo_hz, self.position_hz, self.esc_hz, self.retry_s,
                                self.max_tries, self.param_timeout_s, self.heartbeat_wait_s, self.script_hash,
                                self.parachute, self.vehicle_wait_s)
