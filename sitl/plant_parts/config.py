"""The plant's settings (:class:`PlantConfig`, imported from :mod:`sitl.plant`)."""

from __future__ import annotations

__all__ = ["NonNeg", "PlantConfig", "Positive"]

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

NonNeg = Annotated[float, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]


# 31 fields: settings, one per tunable of docs/sitl.md (a flat table, as the scenario's
# [sitl.plant] sub-table gives them), not state; the parts of the plant each read theirs.
class PlantConfig(BaseModel):
    """Plant settings; every default is documented in docs/sitl.md.

    Noise levels are one standard deviation of white Gaussian noise added to each sample.
    The gyro level is chosen so that a fault-free hover gives rate residuals with a
    maximum near 0.12 rad/s, as the paper reports (section IV.B.1).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    integration_step_s: Annotated[float, Field(gt=0, le=0.01)] = 0.001
    noise: bool = True
    gyro_noise_rad_s: NonNeg = 0.028
    attitude_noise_rad: NonNeg = 0.002
    position_noise_m: NonNeg = 0.003
    velocity_noise_m_s: NonNeg = 0.01
    accel_noise_m_s2: NonNeg = 0.05
    baro_noise_m: NonNeg = 0.05
    rpm_noise_rpm: NonNeg = 10.0
    current_noise_a: NonNeg = 0.05
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gusts: bool = False
    gust_std_m_s: NonNeg = 0.5
    gust_time_constant_s: Positive = 2.0
    gust_update_s: Positive = 0.01
    crash_speed_m_s: Positive = 2.0
    crash_tilt_deg: Annotated[float, Field(gt=0, le=180)] = 60.0
    coaxial_stop_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.1
    reaction_torque: bool = True
    gyro_sign: Literal[1, -1] = -1
    off_mode: Literal["brake", "freewheel"] = "brake"
    battery_voltage_v: Positive = 15.2
    motor_torque_constant_nm_a: Positive = 0.02
    parachute: bool = False
    parachute_drag_area_m2: Positive = 1.6
    parachute_air_density_kg_m3: Positive = 1.225
    parachute_delay_s: NonNeg = 0.5
    parachute_inflation_s: NonNeg = 0.5
    parachute_min_altitude_m: NonNeg = 10.0
    parachute_landing_speed_m_s: Positive = 5.0
    parachute_arm_m: NonNeg = 0.5
