"""Configuration of the daemon ``ftc run``: a pydantic model from a TOML file and ``FTC_``
environment variables (read here, not by pydantic-settings, whose import took 40-60 ms
of a restart's CPU).

Precedence, highest first: command-line flags, environment variables, the TOML file
(``--config``), the defaults below. Nested tables use ``__`` in environment names:
``FTC_CORE__USE_ESC=false`` sets ``[core] use_esc = false``; ``FTC_FLIGHT__LAND_S=60``
sets ``[flight] land_s = 60``. Unknown keys in the file are an error. Nothing is built at
import time: call :func:`load_settings`.

Example file::

    connect = "udpout:127.0.0.1:14560"
    gcs = "udpout:127.0.0.1:14550"
    signing_key_file = "vehicle.key"
    log_dir = "ftc-logs"
    telemetry_timeout_s = 0.5
    [flight]
    takeoff_s = 15.0
    altitude_m = 1.0
    land_s = 68.0
    [core]
    use_esc = true
"""

from __future__ import annotations

import json
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ftc_service.runtime.backends.settings import ArdupilotSettings, checked_endpoint
from ftc_service.control.core import CoreConfig, FlightPlan
from ftc_service.control.detectors import registry
from ftc_service.errors import ConfigError
from ftc_service.gcs.params import GcsFlightSettings

__all__ = ["DaemonSettings", "ENV_NESTED", "ENV_PREFIX", "describe_validation_error", "env_settings",
           "load_settings"]


ENV_PREFIX = "FTC_"
ENV_NESTED = "__"


# 27 fields: settings, one per documented key of ``ftc run`` (docs/daemon.md, "Settings"), not state.
class DaemonSettings(BaseModel):
    """Every setting of ``ftc run`` (see docs/daemon.md for the table)."""

    model_config = ConfigDict(extra="forbid", validate_default=True, allow_inf_nan=False)

    connect: str = Field("udpout:127.0.0.1:14560",
                         description="vehicle link: udpout:HOST:PORT or udpin:HOST:PORT")
    gcs: str | None = Field(None, description="ground-station link (off when unset)")
    log_dir: Path = Field(Path("ftc-logs"), description="directory of events.jsonl and flight.tlog")
    airframe: str = Field("coax_octo_paper", description="shipped airframe name or TOML file")
    mixer_table: Path | None = Field(None, description="mixer table JSON; default: the shipped one")
    system_id: int = Field(1, ge=1, le=255, description="the service's MAVLink system id")
    component_id: int = Field(191, ge=1, le=255,
                              description="the service's component (MAV_COMP_ID_ONBOARD_COMPUTER)")
    vehicle_system_id: int = Field(1, ge=1, le=255, description="system id of the vehicle")
    vehicle_component_id: int = Field(1, ge=0, le=255, description="component id of the vehicle")
    telemetry_timeout_s: float = Field(0.5, ge=0.01, le=60.0,
                                       description="wall time without ATTITUDE before telemetry is lost")
    heartbeat_period_s: float = Field(1.0, ge=0.01, le=60.0, description="HEARTBEAT period (wall s)")
    residual_report_hz: float = Field(5.0, ge=0.0, le=1000.0,
                                      description="NAMED_VALUE_FLOAT residual rate, vehicle time (0: off)")
    stop_at_s: float | None = Field(None, gt=0.0,
                                    description="stop by itself once vehicle time reaches this (s)")
    rt_priority: int = Field(0, ge=0, le=99,
                             description="SCHED_FIFO priority of the daemon (Linux, needs CAP_SYS_NICE); "
                             "0: normal scheduling")
    # --- trust in the links (docs/daemon.md, "What the daemon checks")
    clock_jump_tolerance_s: float = Field(
        0.1, ge=0.001, le=10.0,
        description="an ATTITUDE stamp further ahead of the predicted vehicle time is quarantined (s)")
    clock_reboot_samples: int = Field(
        10, ge=2, le=10000,
        description="consecutive agreeing samples before a new vehicle time base is adopted")
    gcs_profile: Literal["lan", "radio"] = Field(
        "lan", description="relay rates towards the GCS: lan relays everything, radio fits 57600 baud")
    gcs_allow_inject: bool = Field(
        False, description="forward MAV_CMD_INJECT_FAILURE from the GCS to the vehicle")
    # restart: the flight-state journal state.json in log_dir (docs/daemon.md, "The flight-state journal")
    resume_window_s: float = Field(5.0, ge=0.0, le=3600.0,
                                   description="a restarted daemon resumes from a journal written at most "
                                   "this long ago (wall s) if the vehicle flies; 0: always a fresh start")
    allow_degraded_takeoff: bool = Field(
        False, description="a restart that kept a failed set the table does not call controllable may "
        "take off on it (default: take-off held)")
    # hot standby (docs/daemon.md, "Hot standby and fencing")
    state_dir: Path | None = Field(None, description="directory of the journal state.json and the seat "
                                   "file, shared by an active daemon and its standby; default log_dir")
    fencing: bool = Field(False, description="take part in the seat protocol (term in the seat file, seat "
                          "claims to the vehicle), so that a standby can take over")
    standby: bool = Field(False, description="start as the hot standby: shadow the active daemon, take over "
                          "after takeover_s of its silence (implies fencing)")
    takeover_s: float = Field(0.2, ge=0.05, le=0.45, description="silence of the commanding daemon (wall s) "
                              "after which a standby takes over; inside the 0.5 s ESC failsafe")
    flight: FlightPlan = Field(default_factory=FlightPlan)
    core: CoreConfig = Field(default_factory=CoreConfig)
    # --- ground-station control (GCS, docs/daemon.md "Flying from a ground station")
    control: Literal["plan", "gcs"] = Field(
        "plan", description="plan: fly [flight] (scripted runs); gcs: wait disarmed on the ground for a "
        "ground station's commands")
    gcs_identity: Literal["autopilot", "companion"] = Field(
        "autopilot", description="on the GCS link speak for the vehicle as its autopilot (1/1), or stay "
        "the companion computer (1/191) and leave flight commands to the vehicle's autopilot")
    gcs_flight: GcsFlightSettings = Field(default_factory=GcsFlightSettings)
    # --- what flies (docs/daemon.md, "Autopilot backend")
    vehicle_backend: Literal["actuators", "ardupilot"] = Field(
        "actuators", description="actuators: command eight motors every period (octo-ftc's SITL); ardupilot: "
        "observe ArduPilot and switch its mixer through octo-ftc's Lua script")
    ardupilot: ArdupilotSettings = Field(default_factory=ArdupilotSettings)
    # --- which detection and allocation fly (CORE; docs/daemon.md, docs/core.md)
    detector: str = Field("octo", description="a detector of the registry (docs/core.md, \"Parts\"), but "
                          "not one that flies only in ftc simulate (oracle)")

    @field_validator("detector")
    @classmethod
    def _detector(cls, value: str) -> str:
        flown = registry.names(daemon=True)
        choose = f"choose {', '.join(flown[:-1])} or {flown[-1]}"
        if value not in registry.names():
            raise ValueError(f"unknown detector {value!r}; {choose}")
        why = registry.entry(value).simulation_only
        if why is not None:
            raise ValueError(f"the {value} detector {why} and flies only in ftc simulate "
                             f"(--detector {value}); {choose}")
        return value

    @field_validator("connect", "gcs")
    @classmethod
    def _endpoint(cls, value: str | None) -> str | None:
        return checked_endpoint(value)

    # --- link signing (MAVLink 2), per link; see docs/daemon.md "Signing" ---
    signing_key_file: Path | None = Field(
        None, description="vehicle link signing key file (passphrase on its first line); "
        "unset: the vehicle link is unsigned")
    gcs_signing_key_file: Path | None = Field(
        None, description="GCS link signing key file; unset: the GCS link is unsigned "
        "(MAVSDK-Python cannot sign)")



def env_settings(environ: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The settings the ``FTC_`` environment variables give (names case-insensitive).

    ``FTC_NAME`` sets a top-level setting (a JSON object for a table such as ``core``);
    ``FTC_CORE__USE_ESC`` sets ``[core] use_esc``, any depth. Values stay strings for
    pydantic to convert (``true``, ``0.25``); variables that name no setting are ignored.
    """
    environ = os.environ if environ is None else environ
    fields = DaemonSettings.model_fields
    out: dict[str, Any] = {}
    for key, value in environ.items():
        if not key.upper().startswith(ENV_PREFIX):
            continue
        path = key[len(ENV_PREFIX):].lower().split(ENV_NESTED)
        field = fields.get(path[0])
        if field is None:
            continue
        if len(path) == 1:
            table = isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)
            if table:
                try:
                    value = json.loads(value)
                except json.JSONDecodeError:
                    pass  # pydantic names the field and the problem
            _merge(out, {path[0]: value})
            continue
        nested: Any = value
        for part in reversed(path[1:]):
            nested = {part: nested}
        _merge(out, {path[0]: nested})
    return out


def _merge(into: dict[str, Any], new: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``new`` into ``into`` (tables merged key by key, ``new`` wins)."""
    for key, value in new.items():
        if isinstance(value, Mapping) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = dict(value) if isinstance(value, Mapping) else value
    return into


def describe_validation_error(err: ValidationError, origin: str) -> str:
    """One line per problem, each naming the field (``core.use_esc: ...``)."""
    lines = [f"invalid configuration ({origin}):"]
    for e in err.errors():
        where = ".".join(str(p) for p in e["loc"]) or "(top level)"
        lines.append(f"  {where}: {e['msg']}" + (f" (got {e['input']!r})"
                                                  if e.get("type") != "missing" and not isinstance(e.get("input"), dict) else ""))
    return "\n".join(lines)


def load_settings(config_file: Path | None = None, **overrides: Any) -> DaemonSettings:
    """Build the settings from the file, the environment and ``overrides`` (flags).

    ``overrides`` whose value is None are ignored (a flag that was not given).

    Raises
    ------
    ConfigError
        The file is missing or not TOML, or a value is invalid; the message names the
        field and the problem.
    """
    values: dict[str, Any] = {}
    origin = "environment and flags"
    if config_file is not None:
        config_file = Path(config_file)
        if not config_file.is_file():
            raise ConfigError(f"config file {config_file} does not exist")
        try:
            values = tomllib.loads(config_file.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ConfigError(f"config file {config_file} is not valid TOML: {err}") from None
        origin = f"{config_file}, environment and flags"
    _merge(values, env_settings())
    values.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return DaemonSettings.model_validate(values)
    except ValidationError as err:
        raise ConfigError(describe_validation_error(err, origin)) from None
