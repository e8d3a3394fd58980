"""The SITL vehicle's telemetry streams: their rates, what falls due when, the messages
of each and the rule that no one starves the attached controller (part of
:class:`sitl.endpoint.VehicleEndpoint`).

Streams run in simulated time: ATTITUDE (by default once per control period),
LOCAL_POSITION_NED, HIGHRES_IMU, ESC_STATUS, and what ground stations expect
(:mod:`sitl.gcs_telemetry`, ArduPilot's ESC_TELEMETRY_1_TO_4 / 5_TO_8). Each new peer gets
the current frame of every stream at once; the streams start one interval after t = 0.
While a controller is attached, a new rate that would stop ATTITUDE, LOCAL_POSITION_NED or
ESC_STATUS, or slow ATTITUDE below the control rate, is refused
(``stream_changes_refused``); the controller itself may slow its position and ESC streams.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from ftc_link.dialect import ESC_GROUP, MSG_ID_ESC_STATUS, MSG_ID_ESC_TELEMETRY_1_TO_4, MAVLinkEscStatus, esc_groups
from ftc_link.geo import GeoOrigin
from sitl.clock import SitlClock
from sitl.gcs_telemetry import ESC_MESSAGES, STREAMS as GROUND_STREAMS, GroundTelemetry
from sitl.plant import Plant
from sitl.port import Address, SitlPort
from sitl.seat import Controller, ControllerSeat

__all__ = ["GROUND_IDS", "HIGHRES_FIELDS", "NEEDED_STREAMS", "STREAM_IDS", "Stream", "StreamScheduler",
           "hz_to_ns"]

GROUND_IDS = frozenset({*GROUND_STREAMS, MSG_ID_ESC_TELEMETRY_1_TO_4})
STREAM_IDS = (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
              mav.MAVLINK_MSG_ID_HIGHRES_IMU, MSG_ID_ESC_STATUS)
HIGHRES_FIELDS = 0b1_1010_0011_1111  # acc xyz, gyro xyz, abs_pressure, pressure_alt, temperature
# streams a controller needs: turning one off while a controller is attached is refused
NEEDED_STREAMS = (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, MSG_ID_ESC_STATUS)
_NAMES = {mav.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE", mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
          MSG_ID_ESC_STATUS: "ESC_STATUS"}


@dataclass
class Stream:
    msg_id: int
    interval_ns: int      # 0: off
    default_ns: int
    next_due_ns: int = 0


def hz_to_ns(hz: float) -> int:
    return 0 if hz <= 0 else max(1, round(1e9 / hz))


class StreamScheduler:
    """The streams of one vehicle, sent through its port.

    Parameters
    ----------
    plant, port, clock, seat
        The sensor frames, where the messages go, the control period, the controller.
    attitude_hz, position_hz, imu_hz, esc_hz
        Rates in simulated time; ``attitude_hz=None`` means every control period, 0 off.
    origin
        GPS origin of the NED frame (GLOBAL_POSITION_INT, GPS_RAW_INT, GPS_GLOBAL_ORIGIN).
    esc_message
        ``"status"`` (ESC_STATUS), ``"telemetry"`` (ESC_TELEMETRY_1_TO_4 / 5_TO_8) or ``"both"``.
    """

    def __init__(self, plant: Plant, port: SitlPort, clock: SitlClock, seat: ControllerSeat, *,
                 attitude_hz: float | None, position_hz: float, imu_hz: float, esc_hz: float,
                 origin: GeoOrigin, esc_message: str) -> None:
        if esc_message not in ESC_MESSAGES:
            raise ValueError(f"esc_message {esc_message!r}: one of {', '.join(ESC_MESSAGES)}")
        self.plant, self.port, self.clock, self.seat = plant, port, clock, seat
        self.ground = GroundTelemetry(origin)
        self.requester: Controller | None = None  # who sent the PARAM_SET being applied
        self._attitude_per_period = attitude_hz is None
        att_ns = clock.period_ns if attitude_hz is None else hz_to_ns(attitude_hz)
        # t = 0 goes to each new peer with its first frame; the streams start one interval later
        self.streams = {sid: Stream(sid, ns, ns, ns) for sid, ns in zip(
            STREAM_IDS, (att_ns, hz_to_ns(position_hz), hz_to_ns(imu_hz), hz_to_ns(esc_hz)))}
        # what ground stations expect (relayed by the daemon), and ArduPilot's ESC telemetry
        ground = {**{sid: hz_to_ns(hz) for sid, hz in GROUND_STREAMS.items()},
                  MSG_ID_ESC_TELEMETRY_1_TO_4: hz_to_ns(esc_hz) if esc_message != "status" else 0}
        self.streams.update({sid: Stream(sid, ns, ns, ns) for sid, ns in ground.items()})
        if esc_message == "telemetry":
            esc = self.streams[MSG_ID_ESC_STATUS]
            esc.interval_ns = esc.default_ns = esc.next_due_ns = 0
        # ATTITUDE goes last in each frame: a controller stepping on it has the frame's other samples
        self.streams[mav.MAVLINK_MSG_ID_ATTITUDE] = self.streams.pop(mav.MAVLINK_MSG_ID_ATTITUDE)

    # ----- rates ---------------------------------------------------------------------
    def param(self, sid: int) -> tuple[Callable[[], float], Callable[[float], None]]:
        """Getter and setter of stream ``sid``'s rate (Hz) for the parameter table."""
        def get() -> float:
            ns = self.streams[sid].interval_ns
            return 0.0 if ns == 0 else 1e9 / ns

        def set_(hz: float) -> None:
            ns = hz_to_ns(hz)
            reason = self.starves(sid, ns, self.requester)
            if reason:
                self.port.counters["stream_changes_refused"] += 1
                raise ValueError(reason)
            self.set_interval(sid, ns)
        return get, set_

    def starves(self, sid: int, ns: int, src: Controller | None = None) -> str | None:
        """Why a new interval ``ns`` for stream ``sid``, asked for by ``src``, would stop or
        starve the attached controller's telemetry, or None if it would not (or no
        controller is attached). The controller may slow its own position and ESC streams."""
        ctrl = self.seat.controller
        if ctrl is None or sid not in NEEDED_STREAMS or not self.streams[sid].interval_ns:
            return None
        name = _NAMES[sid]
        if ns == 0:
            return f"refused: {name} feeds controller {ctrl[0]}/{ctrl[1]}"
        if sid == mav.MAVLINK_MSG_ID_ATTITUDE and ns > self.clock.period_ns:
            return f"refused: ATTITUDE below the control rate starves the controller"
        # found by ftc bench fuzz: LOCAL_POSITION_NED at 1 mHz from a stranger is as good
        # as off for the controller (the hover drifted and crashed)
        if sid != mav.MAVLINK_MSG_ID_ATTITUDE and src != ctrl and ns > self.streams[sid].default_ns:
            return f"refused: {name} below its {1e9 / self.streams[sid].default_ns:g} Hz starves the controller"
        return None

    def set_interval(self, sid: int, ns: int) -> None:
        stream = self.streams[sid]
        stream.interval_ns = ns
        t_ns = round(self.plant.t_s * 1e9)
        stream.next_due_ns = (t_ns // ns + 1) * ns if ns else 0

    def follow_period(self, old_ns: int, new_ns: int) -> None:
        """The control period changed: an ATTITUDE stream at the control period follows it."""
        att = self.streams[mav.MAVLINK_MSG_ID_ATTITUDE]
        if att.default_ns == old_ns and self._attitude_per_period:
            att.default_ns = new_ns
        if att.interval_ns == old_ns and self._attitude_per_period:
            self.set_interval(att.msg_id, new_ns)

    # ----- messages ------------------------------------------------------------------
    def encode(self, sid: int) -> list[mav.MAVLink_message]:
        """The messages of stream ``sid`` from the plant's current sensor frame."""
        s = self.plant.sense()
        t_ms = round(s.t_s * 1e3) & 0xFFFFFFFF
        t_us = round(s.t_s * 1e6)
        tx = self.port.mav
        if sid == mav.MAVLINK_MSG_ID_ATTITUDE:
            return [tx.attitude_encode(t_ms, s.roll_rad, s.pitch_rad, s.yaw_rad, s.p_rad_s, s.q_rad_s, s.r_rad_s)]
        if sid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v = s.pos_ned_m, s.vel_ned_m_s
            return [tx.local_position_ned_encode(t_ms, p[0], p[1], p[2], v[0], v[1], v[2])]
        if sid in GROUND_IDS:
            return self.ground.encode(sid, s)
        if sid == mav.MAVLINK_MSG_ID_HIGHRES_IMU:
            a, g = s.accel_body_m_s2, s.gyro_rad_s
            pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * s.pressure_alt_m) ** 5.25588
            return [tx.highres_imu_encode(t_us, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0,
                                          pressure_hpa, 0.0, s.pressure_alt_m, 25.0, HIGHRES_FIELDS)]
        # one ESC_STATUS per group of ESC_GROUP motors, the last one padded with zeros
        groups = esc_groups(len(s.rpm))
        pad = [0] * (groups * ESC_GROUP - len(s.rpm))
        rpm = [int(round(r)) for r in s.rpm] + pad
        cur = s.current_a.tolist() + [0.0] * len(pad)
        volt = [s.voltage_v] * ESC_GROUP
        return [MAVLinkEscStatus(k, t_us, rpm[k:k + ESC_GROUP], volt, cur[k:k + ESC_GROUP])
                for k in range(0, groups * ESC_GROUP, ESC_GROUP)]

    def publish_due(self) -> None:
        """Send every stream message that fell due at the plant's current time."""
        if not self.port.peers:
            return
        t_ns = round(self.plant.t_s * 1e9)
        for stream in self.streams.values():
            if stream.interval_ns and t_ns >= stream.next_due_ns:
                for msg in self.encode(stream.msg_id):
                    self.port.send(msg)
                stream.next_due_ns += stream.interval_ns
                if stream.next_due_ns <= t_ns:  # fell behind (no peers for a while): back on the grid
                    stream.next_due_ns = (t_ns // stream.interval_ns + 1) * stream.interval_ns

    def publish_all(self, to: Address) -> None:
        """The current sensor frame, every stream that is on, to one peer."""
        for stream in self.streams.values():
            if stream.interval_ns:
                for msg in self.encode(stream.msg_id):
                    self.port.send(msg, to)
