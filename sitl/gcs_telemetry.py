"""The telemetry ground stations expect, from the SITL: global position and GPS from the
GPS origin, the battery, attitude as a quaternion, the HUD, and ArduPilot's ESC telemetry.

:class:`GroundTelemetry` encodes one stream's messages from a sensor frame
(:class:`sitl.plant.SensorFrame`); the endpoint schedules the streams
(:data:`STREAMS`, rates settable like the others). The NED frame is anchored at the GPS
origin (:class:`ftc_link.geo.GeoOrigin`): GLOBAL_POSITION_INT, GPS_RAW_INT and
GPS_GLOBAL_ORIGIN follow from it (``relative_alt`` is height above the origin). The
battery (:class:`sitl.battery.Battery`) draws the motors' modelled current;
SYS_STATUS carries its voltage, current and remaining charge, ESC_TELEMETRY_1_TO_4 /
5_TO_8 each motor's rpm, current, the pack voltage and a temperature rising with current.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mav

from ftc_link.dialect import ESC_GROUP, MSG_ID_ESC_TELEMETRY_1_TO_4, esc_groups
from ftc_link.geo import GeoOrigin
from sitl.battery import Battery

__all__ = ["GroundTelemetry", "STREAMS", "ESC_MESSAGES", "SENSORS"]

#: Stream id -> default rate (Hz). ESC_TELEMETRY_1_TO_4's id stands for both halves.
STREAMS = {
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mav.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 1.0,
}
#: ``--esc-message``: which ESC messages the ESC stream sends.
ESC_MESSAGES = ("status", "telemetry", "both")
SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS
           | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_SENSOR_BATTERY)
ESC_AMBIENT_C = 25.0
ESC_HEATING_C_PER_A = 2.0
#: ArduPilot's ESC telemetry messages, one per group of ESC_GROUP motors (up to twelve).
_ESC_TELEMETRY_MESSAGES = (apm.MAVLink_esc_telemetry_1_to_4_message, apm.MAVLink_esc_telemetry_5_to_8_message,
                           apm.MAVLink_esc_telemetry_9_to_12_message)


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


class GroundTelemetry:
    """Encoder of the streams of :data:`STREAMS` and of ESC_TELEMETRY.

    Parameters
    ----------
    origin:
        The GPS origin of the NED frame.
    battery:
        The simulated battery (a fresh pack by default).
    """

    def __init__(self, origin: GeoOrigin, battery: Battery | None = None) -> None:
        self.origin = origin
        self.battery = battery or Battery()
        self._esc_count = 0

    def _battery(self, s):
        return self.battery.update(s.t_s, float(s.current_a.sum()))

    def encode(self, sid: int, s) -> list[mav.MAVLink_message]:
        """The messages of stream ``sid`` for the sensor frame ``s``."""
        t_ms = round(s.t_s * 1e3) & 0xFFFFFFFF
        t_us = round(s.t_s * 1e6)
        p, v = s.pos_ned_m, s.vel_ned_m_s
        if sid == MSG_ID_ESC_TELEMETRY_1_TO_4:
            return self.esc_telemetry(s)
        if sid == mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            o = self.origin
            return [mav.MAVLink_gps_global_origin_message(round(o.lat_deg * 1e7), round(o.lon_deg * 1e7),
                                                          round(o.alt_m * 1e3), t_us)]
        if sid == mav.MAVLINK_MSG_ID_SYS_STATUS:
            b = self._battery(s)
            # the geofence is the daemon's (it refuses targets beyond it): healthy, never breached here
            health = SENSORS | mav.MAV_SYS_STATUS_GEOFENCE
            return [mav.MAVLink_sys_status_message(SENSORS, SENSORS, health, 0, round(b.voltage_v * 1e3),
                                                   min(32767, round(b.current_a * 100)), round(b.remaining * 100),
                                                   0, 0, 0, 0, 0, 0, 0, 0, 0)]
        if sid == mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = _quaternion(s.roll_rad, s.pitch_rad, s.yaw_rad)
            return [mav.MAVLink_attitude_quaternion_message(t_ms, *q, s.p_rad_s, s.q_rad_s, s.r_rad_s, [0.0] * 4)]
        lat, lon, alt = self.origin.to_global(float(p[0]), float(p[1]), float(p[2]))
        heading_deg = math.degrees(s.yaw_rad) % 360.0
        ground_m_s = math.hypot(float(v[0]), float(v[1]))
        if sid == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return [mav.MAVLink_global_position_int_message(
                t_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3), round(-float(p[2]) * 1e3),
                round(float(v[0]) * 100), round(float(v[1]) * 100), round(float(v[2]) * 100),
                round(heading_deg * 100) % 36000)]
        if sid == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            cog = math.degrees(math.atan2(float(v[1]), float(v[0]))) % 360.0 if ground_m_s > 0.2 else 0.0
            return [mav.MAVLink_gps_raw_int_message(
                t_us, mav.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3), 80, 120,
                round(ground_m_s * 100), round(cog * 100) % 36000, 14)]
        if sid == mav.MAVLINK_MSG_ID_VFR_HUD:
            throttle = round(100 * float(s.rpm.mean()) / max(1.0, float(s.rpm.max()) * 1.6)) if s.rpm.max() > 0 else 0
            return [mav.MAVLink_vfr_hud_message(ground_m_s, ground_m_s, round(heading_deg) % 360, min(100, throttle),
                                                alt, -float(v[2]))]
        return []

    def esc_telemetry(self, s) -> list[mav.MAVLink_message]:
        """ESC_TELEMETRY_1_TO_4, 5_TO_8 (and 9_TO_12) of one sensor frame: one per group of
        ESC_GROUP motors, the last one padded with zeros."""
        b = self._battery(s)
        self._esc_count = (self._esc_count + 1) & 0xFFFF
        n = len(s.rpm)
        pad = [0] * (esc_groups(n) * ESC_GROUP - n)
        rpm = [max(0, min(0xFFFF, round(float(r)))) for r in s.rpm] + pad
        cur = [max(0, min(0xFFFF, round(float(c) * 100))) for c in s.current_a] + pad
        temp = [max(0, min(255, round(ESC_AMBIENT_C + ESC_HEATING_C_PER_A * float(c)))) for c in s.current_a] + pad
        volt = [max(0, min(0xFFFF, round(b.voltage_v * 100)))] * ESC_GROUP
        used = [max(0, min(0xFFFF, round(b.consumed_mah / n)))] * ESC_GROUP   # the battery's share per motor
        count = [self._esc_count] * ESC_GROUP
        return [cls(temp[k:k + ESC_GROUP], volt, cur[k:k + ESC_GROUP], used, rpm[k:k + ESC_GROUP], count)
                for cls, k in zip(_ESC_TELEMETRY_MESSAGES, range(0, len(rpm), ESC_GROUP))]
