"""The MAVLink vehicle endpoint of ``ftc sitl``: the plant behind a UDP socket.

System 1, component 1, HEARTBEAT type MAV_TYPE_OCTOROTOR, MAVLink 2 (common dialect);
HEARTBEAT ``custom_mode`` bit 0 is set in lockstep, clear in realtime. Every peer heard
from (with at least one accepted message) gets the streams (ATTITUDE,
LOCAL_POSITION_NED, HIGHRES_IMU, ESC_STATUS), the 1 Hz heartbeat and answers to its
requests; a peer silent for more than ``peer_timeout_s`` of wall time is dropped. With
a fixed peer (``--listen udpout:HOST:PORT``) the vehicle sends first, to that address,
and its connected socket takes datagrams from it only.

Receiving goes through the shared link layer (:class:`ftc_link.framing.FrameParser`):
malformed input, unknown message ids and, with a signing key, unsigned / badly signed /
replayed packets are counted and dropped there; with a key everything sent is signed.

Motor commands are SET_ACTUATOR_CONTROL_TARGET (group 0) and HIL_ACTUATOR_CONTROLS,
accepted from one controller (system, component) at a time: the first that commands
the vehicle, until it has been silent for ``peer_timeout_s``; others are refused and
counted (``motor_commands_refused``). While a controller is attached, PARAM_SET and
SET_MESSAGE_INTERVAL that would stop ATTITUDE, LOCAL_POSITION_NED or ESC_STATUS, or slow
ATTITUDE below the control rate, are refused (``stream_changes_refused``). In lockstep
each motor command advances the plant by one control period and then the messages that
fell due are sent; in realtime the plant follows the wall clock and an ESC failsafe
stops the motors when commands stop. Under a flood the realtime loop reads at most
``max_datagrams_per_period`` datagrams per control period (the controller's are always
read) and drops the rest unparsed (``flood_dropped``); ``max_lag_ms`` is how late the
physics ran behind its wall-clock schedule at worst.

Fault injection is MAV_CMD_INJECT_FAILURE (420), param1 = 101 (motor), param2 = type
(0 ok, 1 off, 2 stuck, 4 = FAILURE_TYPE_WRONG used for a propeller loss, 5 slow =
partial with param4 = remaining effectiveness), param3 = motor 1-8 (0: all eight, as
MAVLink defines instance 0; only with ``allow_inject_all``). octo-ftc
extension: param5 > 0 asks for the fault at simulated time param5 + param6 (param6
carries what float32 loses of the time); a time already past applies at once; NaN
param5 (unused, as MAVSDK sends it) is now; an infinite param5 or param6 is DENIED. Bad datagrams and messages for other systems are
counted and dropped.

MAV_CMD_DO_PARACHUTE (208): param1 = 2 (PARACHUTE_RELEASE) from the controller (its ids
and its address) releases the plant's parachute (:meth:`sitl.plant.Plant.release_parachute`:
ACCEPTED, or DENIED with a STATUSTEXT saying why: none fitted, too low, on the ground,
already released; a retransmission, confirmation > 0, of an accepted release is
ACCEPTED); from anyone else DENIED; param1 = 0 / 1 (disable / enable) are ACCEPTED and
change nothing.
"""

from __future__ import annotations

__all__ = ["DatagramPort", "VehicleEndpoint", "LOCKSTEP_FLAG"]

import math
import socket
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mav

from ftc_link.dialect import MSG_ID_ESC_STATUS, MAVLinkEscStatus
from ftc_link.framing import FrameParser, LinkStats, is_display_only
from ftc_link.dialect import MSG_ID_ESC_TELEMETRY_1_TO_4
from ftc_link.geo import DEFAULT_ORIGIN, GeoOrigin
from ftc_link.signing import Signer, Verdict, Verifier
from ftc_link.udp import recv_datagram
from sitl.gcs_telemetry import ESC_MESSAGES, STREAMS as GROUND_STREAMS, GroundTelemetry
from sitl.params import Param, ParamTable
from sitl.plant import Plant
from sitl.truth import RunLogs

SYSTEM_ID = 1
COMPONENT_ID = 1
FAILURE_TYPE_PROP_LOSS = mav.FAILURE_TYPE_WRONG  # 4: spins, rpm healthy, no thrust
FAILURE_TYPES = {
    mav.FAILURE_TYPE_OK: "ok",
    mav.FAILURE_TYPE_OFF: "off",
    mav.FAILURE_TYPE_STUCK: "stuck",
    FAILURE_TYPE_PROP_LOSS: "prop_loss",
    mav.FAILURE_TYPE_SLOW: "partial",
}
GROUND_IDS = frozenset({*GROUND_STREAMS, MSG_ID_ESC_TELEMETRY_1_TO_4})
STREAM_IDS = (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
              mav.MAVLINK_MSG_ID_HIGHRES_IMU, MSG_ID_ESC_STATUS)
HIGHRES_FIELDS = 0b1_1010_0011_1111  # acc xyz, gyro xyz, abs_pressure, pressure_alt, temperature
_RTT_WINDOW = 4096
# fast path for motor commands: msg id -> (CRC_EXTRA, payload struct, index of controls[0])
_FAST = {
    mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: (
        mav.MAVLink_set_actuator_control_target_message.crc_extra, struct.Struct("<Q8fBBB"), 1),
    mav.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS: (
        mav.MAVLink_hil_actuator_controls_message.crc_extra, struct.Struct("<QQ16fB"), 2),
}


LOCKSTEP_FLAG = 1  # HEARTBEAT custom_mode bit 0: the vehicle runs in lockstep
_SIGNED_LEN = 13
#: The controller's ids from a new address take over only after its own address has been
#: silent this long (wall s): a restarted controller (a new UDP port) needs longer than this
#: to start, a stranger forging the ids while the controller commands is refused.
ADDRESS_HANDOFF_S = 0.1
# streams a controller needs: turning one off while a controller is attached is refused
NEEDED_STREAMS = (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, MSG_ID_ESC_STATUS)
Controller = tuple[int, int]  # (system, component)
#: Parameters that change how the attached controller is served (its period, its ESC
#: failsafe and silence timeouts, fault injection): while a controller is attached only
#: it may set them (a stranger's SITL_CTRL_DT = 1e-9 stalled the realtime physics and
#: crashed the vehicle; SITL_PEER_TMO = 0 would hand the motors to the next commander).
CONTROLLER_PARAMS = frozenset({"SITL_CTRL_DT", "SITL_CMD_TMO", "SITL_PEER_TMO", "SITL_INJECT_EN"})


@dataclass
class _Stream:
    msg_id: int
    interval_ns: int      # 0: off
    default_ns: int
    next_due_ns: int = 0


def _whole(x: float) -> int | None:
    """A float command parameter as an integer; None if it is NaN, infinite or fractional."""
    return int(x) if math.isfinite(x) and x == int(x) else None


def _hz_to_ns(hz: float) -> int:
    return 0 if hz <= 0 else max(1, round(1e9 / hz))


class DatagramPort(Protocol):
    """What the endpoint's logic sends through: a UDP socket, or a stand-in in tests and
    offline replays (:meth:`VehicleEndpoint.serve` alone needs a real socket)."""

    def sendto(self, data: bytes, address: tuple[str, int], /) -> int: ...
    def send(self, data: bytes, /) -> int: ...


class VehicleEndpoint:
    """Serve one :class:`Plant` over a bound UDP socket.

    Parameters
    ----------
    plant
        The plant (already holding any scheduled scenario faults).
    sock
        A bound UDP socket (:func:`ftc_link.udp.open_udp_socket`); for the logic alone,
        anything with ``sendto(data, addr)`` and ``send(data)`` (tests use a memory port;
        only :meth:`serve` reads from it).
    lockstep
        One control period per motor command (True) or follow the wall clock (False).
    control_period_s
        Simulated time per lockstep command and the realtime physics step (s).
    attitude_hz, position_hz, imu_hz, esc_hz
        Stream rates in simulated time; ``attitude_hz=None`` means every control period,
        0 turns a stream off.
    signing_key
        32-byte MAVLink 2 signing secret (:mod:`ftc_link.signing`): everything sent is
        signed, unsigned / badly signed / replayed input dropped and counted. None: unsigned.
    allow_inject_all
        Accept MAV_CMD_INJECT_FAILURE instance 0 (all motors); DENIED otherwise.
    remote
        The fixed peer of a ``udpout`` listen address (``sock`` is connected to it), or None.
    clock
        Wall clock (s, monotonic); tests give a manual one.
    max_datagrams_per_period
        Realtime receive budget per control period (the controller's datagrams excepted).
    origin
        GPS origin of the NED frame (GLOBAL_POSITION_INT, GPS_RAW_INT, GPS_GLOBAL_ORIGIN).
    esc_message
        ESC messages of the ESC stream: ``"status"`` (ESC_STATUS), ``"telemetry"``
        (ESC_TELEMETRY_1_TO_4 / 5_TO_8) or ``"both"``.
    """

    def __init__(self, plant: Plant, sock: DatagramPort, *, lockstep: bool = True,
                 control_period_s: float = 0.005, attitude_hz: float | None = None,
                 position_hz: float = 50.0, imu_hz: float = 50.0, esc_hz: float = 100.0,
                 command_timeout_s: float = 0.5, peer_timeout_s: float = 5.0,
                 inject_enabled: bool = True, logs: RunLogs | None = None,
                 stop_at_s: float | None = None, log: Callable[[str], None] | None = None,
                 signing_key: bytes | None = None, allow_inject_all: bool = False,
                 remote: tuple[str, int] | None = None, clock: Callable[[], float] = time.monotonic,
                 max_datagrams_per_period: int = 64, origin: GeoOrigin = DEFAULT_ORIGIN,
                 esc_message: str = "both") -> None:
        if esc_message not in ESC_MESSAGES:
            raise ValueError(f"esc_message {esc_message!r}: one of {', '.join(ESC_MESSAGES)}")
        self.plant = plant
        self.ground = GroundTelemetry(origin)
        self.sock = sock
        self.remote = remote
        self.allow_inject_all = allow_inject_all
        self.max_datagrams_per_period = max_datagrams_per_period
        self._clock = clock
        self.link_stats = LinkStats()
        self._verifier = Verifier(signing_key) if signing_key is not None else None
        self._signer = Signer(signing_key) if signing_key is not None else None
        self._parser = FrameParser(self.link_stats, self._verifier)
        self.controller: Controller | None = None
        self._param_src: Controller | None = None  # who sent the PARAM_SET being applied
        self._controller_heard = 0.0
        self._controller_addr: tuple[str, int] | None = None
        self._heard: set[tuple[str, int]] = set()
        self._budget_period = -1
        self._budget_used = 0
        self.max_lag_ns = 0
        self._realtime_started = False
        self.lockstep = lockstep
        self.period_ns = max(1, round(control_period_s * 1e9))
        self.command_timeout_s = command_timeout_s
        self.peer_timeout_s = peer_timeout_s
        self.inject_enabled = inject_enabled
        self.logs = logs
        self.stop_at_s = stop_at_s
        self._log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self._tx = mav.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self._attitude_per_period = attitude_hz is None
        att_ns = self.period_ns if attitude_hz is None else _hz_to_ns(attitude_hz)
        # t = 0 goes to each new peer with its first frame; the streams start one interval later
        self.streams = {sid: _Stream(sid, ns, ns, ns) for sid, ns in zip(
            STREAM_IDS, (att_ns, _hz_to_ns(position_hz), _hz_to_ns(imu_hz), _hz_to_ns(esc_hz)))}
        # what ground stations expect (relayed by the daemon), and ArduPilot's ESC telemetry
        ground = {**{sid: _hz_to_ns(hz) for sid, hz in GROUND_STREAMS.items()},
                  MSG_ID_ESC_TELEMETRY_1_TO_4: _hz_to_ns(esc_hz) if esc_message != "status" else 0}
        self.streams.update({sid: _Stream(sid, ns, ns, ns) for sid, ns in ground.items()})
        if esc_message == "telemetry":
            esc = self.streams[MSG_ID_ESC_STATUS]
            esc.interval_ns = esc.default_ns = esc.next_due_ns = 0
        # ATTITUDE goes last in each frame: a controller stepping on it has the frame's other samples
        self.streams[mav.MAVLINK_MSG_ID_ATTITUDE] = self.streams.pop(mav.MAVLINK_MSG_ID_ATTITUDE)
        self.peers: dict[tuple[str, int], float] = {}
        self.counters = {"datagrams": 0, "bad_datagrams": 0, "not_for_us": 0, "unsupported_commands": 0,
                         "motor_commands": 0, "motor_commands_refused": 0, "stream_changes_refused": 0,
                         "param_sets_refused": 0, "faults_accepted": 0, "peers_dropped": 0,
                         "handler_errors": 0,
                         "flood_dropped": 0, "late_steps": 0}
        self._rtt_ns = np.zeros(_RTT_WINDOW, dtype=np.int64)
        self._rtt_count = 0
        self._last_inject_key: tuple | None = None
        self._last_command_wall: float | None = None
        self._failsafe = False
        self._next_heartbeat = 0.0
        self._next_housekeeping = 0.0
        self._crash_reported = False
        self._wall0 = clock()
        self._sim0_ns = round(plant.t_s * 1e9)
        self.params = self._make_params()
        self.stopped = False
        if remote is not None:  # udpout: the vehicle sends first, to its one peer
            self.peers[remote] = clock()

    # ----- parameters ------------------------------------------------------------
    def _stream_param(self, sid: int) -> tuple[Callable[[], float], Callable[[float], None]]:
        def get() -> float:
            ns = self.streams[sid].interval_ns
            return 0.0 if ns == 0 else 1e9 / ns

        def set_(hz: float) -> None:
            ns = _hz_to_ns(hz)
            reason = self._starves(sid, ns, self._param_src)
            if reason:
                self.counters["stream_changes_refused"] += 1
                raise ValueError(reason)
            self._set_interval(sid, ns)
        return get, set_

    def _starves(self, sid: int, ns: int, src: Controller | None = None) -> str | None:
        """Why a new interval ``ns`` for stream ``sid``, asked for by ``src``, would stop or
        starve the attached controller's telemetry, or None if it would not (or no
        controller is attached). The controller may slow its own position and ESC streams."""
        if self.controller is None or sid not in NEEDED_STREAMS or not self.streams[sid].interval_ns:
            return None
        name = {mav.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE", mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                "LOCAL_POSITION_NED", MSG_ID_ESC_STATUS: "ESC_STATUS"}[sid]
        if ns == 0:
            return f"refused: {name} feeds controller {self.controller[0]}/{self.controller[1]}"
        if sid == mav.MAVLINK_MSG_ID_ATTITUDE and ns > self.period_ns:
            return f"refused: ATTITUDE below the control rate starves the controller"
        # found by ftc bench fuzz: LOCAL_POSITION_NED at 1 mHz from a stranger is as good
        # as off for the controller (the hover drifted and crashed)
        if sid != mav.MAVLINK_MSG_ID_ATTITUDE and src != self.controller and ns > self.streams[sid].default_ns:
            return f"refused: {name} below its {1e9 / self.streams[sid].default_ns:g} Hz starves the controller"
        return None

    def _make_params(self) -> ParamTable:
        c = self.counters
        a, lp, imu, esc = (self._stream_param(s) for s in STREAM_IDS)
        def counter(key):  # noqa: E306
            return lambda: float(c[key])
        return ParamTable([
            Param("SITL_INJECT_EN", lambda: float(self.inject_enabled),
                  lambda v: setattr(self, "inject_enabled", v != 0.0), "1: accept MAV_CMD_INJECT_FAILURE"),
            Param("SITL_CTRL_DT", lambda: self.period_ns * 1e-9, self.set_control_period,
                  "control period: simulated time per lockstep command (s)"),
            Param("SITL_CMD_TMO", lambda: self.command_timeout_s,
                  lambda v: setattr(self, "command_timeout_s", v), "realtime ESC failsafe timeout (s)"),
            Param("SITL_PEER_TMO", lambda: self.peer_timeout_s,
                  lambda v: setattr(self, "peer_timeout_s", v), "drop a peer silent this long (s, wall)"),
            Param("SITL_ATT_HZ", *a, "ATTITUDE rate (Hz, 0 off)"),
            Param("SITL_LPOS_HZ", *lp, "LOCAL_POSITION_NED rate (Hz, 0 off)"),
            Param("SITL_IMU_HZ", *imu, "HIGHRES_IMU rate (Hz, 0 off)"),
            Param("SITL_ESC_HZ", *esc, "ESC_STATUS rate (Hz, 0 off)"),
            Param("SITL_LOCKSTEP", lambda: float(self.lockstep), None, "1: lockstep, 0: realtime"),
            Param("SITL_SEED", lambda: float(self.plant.seed), None, "noise seed"),
            Param("SITL_NOISE", lambda: float(self.plant.config.noise), None, "1: sensor noise on"),
            Param("SITL_TIME_S", lambda: self.plant.t_s, None, "simulated time (s)"),
            Param("STAT_BAD_PKT", counter("bad_datagrams"), None, "malformed datagrams dropped"),
            Param("STAT_NOT_US", counter("not_for_us"), None, "messages for other systems dropped"),
            Param("STAT_UNSUP_CMD", counter("unsupported_commands"), None, "commands answered UNSUPPORTED"),
            Param("STAT_MOTOR_CMD", counter("motor_commands"), None, "motor commands received"),
            Param("STAT_MOTOR_REF", counter("motor_commands_refused"), None,
                  "motor commands refused (not from the controller)"),
            Param("STAT_RT_MED_US", lambda: self.roundtrip_stats_us()[0], None,
                  "median SITL time per lockstep command, receive to last send (us)"),
            Param("STAT_RT_P99_US", lambda: self.roundtrip_stats_us()[1], None,
                  "99th percentile of the same (us)"),
        ])

    def set_control_period(self, period_s: float) -> None:
        """Change the simulated time per lockstep command / realtime step (s), in (0, 1].

        An ATTITUDE stream that runs at the control period (the default) follows it, so a
        lockstep controller still gets one ATTITUDE per command.
        """
        if not 0.0 < period_s <= 1.0:
            raise ValueError(f"SITL_CTRL_DT must be in (0, 1] s, not {period_s:g}")
        old_ns, new_ns = self.period_ns, max(1, round(period_s * 1e9))
        self.period_ns = new_ns
        att = self.streams[mav.MAVLINK_MSG_ID_ATTITUDE]
        if att.default_ns == old_ns and self._attitude_per_period:
            att.default_ns = new_ns
        if att.interval_ns == old_ns and self._attitude_per_period:
            self._set_interval(att.msg_id, new_ns)

    def roundtrip_stats_us(self) -> tuple[float, float]:
        """Median and p99 of the SITL-side time per lockstep command (us), last 4096."""
        n = min(self._rtt_count, _RTT_WINDOW)
        if n == 0:
            return 0.0, 0.0
        window = self._rtt_ns[:n] / 1e3
        return float(np.median(window)), float(np.percentile(window, 99))

    def _set_interval(self, sid: int, ns: int) -> None:
        stream = self.streams[sid]
        stream.interval_ns = ns
        t_ns = round(self.plant.t_s * 1e9)
        stream.next_due_ns = (t_ns // ns + 1) * ns if ns else 0

    # ----- sending -----------------------------------------------------------------
    def _send(self, msg: mav.MAVLink_message, to: tuple[str, int] | None = None) -> None:
        buf = msg.pack(self._tx)
        if self._signer is not None:
            buf = self._signer.sign_packet(buf)
        targets = (to,) if to is not None else tuple(self.peers)
        for addr in targets:
            try:
                if addr == self.remote:
                    self.sock.send(buf)  # the connected socket of a fixed peer
                else:
                    self.sock.sendto(buf, addr)
                self.link_stats.sent += 1
            except OSError:
                self.link_stats.unsent += 1  # a peer that went away; it expires on its own

    ground_ids = GROUND_IDS

    def _encode(self, sid: int) -> list[mav.MAVLink_message]:
        s = self.plant.sense()
        t_ms = round(s.t_s * 1e3) & 0xFFFFFFFF
        t_us = round(s.t_s * 1e6)
        tx = self._tx
        if sid == mav.MAVLINK_MSG_ID_ATTITUDE:
            return [tx.attitude_encode(t_ms, s.roll_rad, s.pitch_rad, s.yaw_rad, s.p_rad_s, s.q_rad_s, s.r_rad_s)]
        if sid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v = s.pos_ned_m, s.vel_ned_m_s
            return [tx.local_position_ned_encode(t_ms, p[0], p[1], p[2], v[0], v[1], v[2])]
        if sid in self.ground_ids:
            return self.ground.encode(sid, s)
        if sid == mav.MAVLINK_MSG_ID_HIGHRES_IMU:
            a, g = s.accel_body_m_s2, s.gyro_rad_s
            pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * s.pressure_alt_m) ** 5.25588
            return [tx.highres_imu_encode(t_us, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0,
                                          pressure_hpa, 0.0, s.pressure_alt_m, 25.0, HIGHRES_FIELDS)]
        rpm = [int(round(r)) for r in s.rpm]
        cur = s.current_a.tolist()
        volt = [s.voltage_v] * 4
        return [MAVLinkEscStatus(0, t_us, rpm[0:4], volt, cur[0:4]),
                MAVLinkEscStatus(4, t_us, rpm[4:8], volt, cur[4:8])]

    def publish_due(self) -> None:
        """Send every stream message that fell due at the plant's current time."""
        if not self.peers:
            return
        t_ns = round(self.plant.t_s * 1e9)
        for stream in self.streams.values():
            if stream.interval_ns and t_ns >= stream.next_due_ns:
                for msg in self._encode(stream.msg_id):
                    self._send(msg)
                stream.next_due_ns += stream.interval_ns
                if stream.next_due_ns <= t_ns:  # fell behind (no peers for a while): back on the grid
                    stream.next_due_ns = (t_ns // stream.interval_ns + 1) * stream.interval_ns

    def publish_all(self, to: tuple[str, int]) -> None:
        """The current sensor frame, every stream that is on, to one peer."""
        for stream in self.streams.values():
            if stream.interval_ns:
                for msg in self._encode(stream.msg_id):
                    self._send(msg, to)

    def _heartbeat(self, to: tuple[str, int] | None = None) -> None:
        if self.plant.crashed:
            status = mav.MAV_STATE_EMERGENCY
        elif self.plant.on_ground:
            status = mav.MAV_STATE_STANDBY
        else:
            status = mav.MAV_STATE_ACTIVE
        custom_mode = LOCKSTEP_FLAG if self.lockstep else 0
        self._send(self._tx.heartbeat_encode(mav.MAV_TYPE_OCTOROTOR, mav.MAV_AUTOPILOT_GENERIC,
                                             mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, status), to)

    def statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO,
                   to: tuple[str, int] | None = None) -> None:
        self._send(self._tx.statustext_encode(severity, text[:50].encode()), to)

    def _param_value(self, index: int, to: tuple[str, int]) -> None:
        p = self.params.at(index)
        if p is not None:
            self._send(self._tx.param_value_encode(p.name.encode(), float(p.get()), mav.MAV_PARAM_TYPE_REAL32,
                                                   len(self.params), index), to)

    # ----- receiving -----------------------------------------------------------------
    def handle_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """Decode one datagram and act on each accepted message in it."""
        t0 = time.perf_counter_ns()
        self.counters["datagrams"] += 1
        fast = self._fast_motor_command(data, addr) if addr in self._heard else None
        if fast is not None:
            if fast:
                self._record_rtt(t0)
            return
        malformed = self.link_stats.malformed
        msgs = self._parser.parse(data, t0)
        if self.link_stats.malformed != malformed:
            self.counters["bad_datagrams"] += 1
        acted = [m for m in msgs if not is_display_only(m)]  # unsigned HEARTBEAT on a signed link
        if not acted:
            return
        now = self._clock()
        is_new = addr not in self._heard or addr not in self.peers
        self._heard.add(addr)
        self.peers[addr] = now
        if is_new:
            self._heartbeat(addr)
            self.publish_all(addr)
        stepped = False
        for m in acted:
            try:
                if (m.get_srcSystem(), m.get_srcComponent()) == self.controller and addr == self._controller_addr:
                    self._controller_heard = now
                stepped |= self._dispatch(m, addr, now)
            except Exception as err:  # noqa: BLE001 - network input is never fatal
                self.counters["handler_errors"] += 1
                self._log(f"ftc sitl: dropped {m.get_type()} from {addr[0]}:{addr[1]}: "
                          f"{type(err).__name__}: {err}")
        if stepped:
            self._record_rtt(t0)

    def _record_rtt(self, t0_ns: int) -> None:
        """One lockstep step's SITL-side time, receive (``t0_ns``) to last send."""
        self._rtt_ns[self._rtt_count % _RTT_WINDOW] = time.perf_counter_ns() - t0_ns
        self._rtt_count += 1

    def _fast_motor_command(self, data: bytes, addr: tuple[str, int]) -> bool | None:
        """Decode a lone MAVLink 2 motor command without the generic parser.

        Returns whether the plant stepped, or None (nothing done) for anything else,
        which then takes the normal path. The CRC is checked as pymavlink would; the
        payload's trailing zeros, which MAVLink 2 truncates, are restored. With a key,
        the signature is verified here (the verdict counted as the parser would).
        """
        n = len(data)
        if n < 12 or data[0] != mav.PROTOCOL_MARKER_V2:
            return None
        flags = data[2]
        if flags == 0:
            if n != data[1] + 12 or self._verifier is not None:
                return None  # unsigned on a signed link: the parser counts it
        elif flags != mav.MAVLINK_IFLAG_SIGNED or self._verifier is None or n != data[1] + 12 + _SIGNED_LEN:
            return None
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        fast = _FAST.get(msg_id)
        if fast is None:
            return None
        crc_extra, layout, first = fast
        end = data[1] + 10
        crc = mav.x25crc(data[1:end])
        crc.accumulate(bytes((crc_extra,)))
        if crc.crc != (data[end] | (data[end + 1] << 8)):
            return None
        if self._verifier is not None:
            verdict = self._verifier.check(data)
            if verdict is not Verdict.OK:
                stats = self.link_stats
                if verdict is Verdict.BAD_SIGNATURE:
                    stats.bad_signature += 1
                else:
                    stats.replayed += 1
                return False
        self.link_stats.received += 1
        fields = layout.unpack(data[10:end].ljust(layout.size, b"\0")[:layout.size])
        if msg_id == mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
            group, target_system, target_component = fields[9], fields[10], fields[11]
            if target_system not in (0, SYSTEM_ID) or target_component not in (0, COMPONENT_ID):
                self.counters["not_for_us"] += 1
                return False
            if group != 0:
                return False
        now = self._clock()
        self.peers[addr] = now
        return self._motor_command(fields[first:first + 8], now, (data[5], data[6]), addr)

    def _for_us(self, m: mav.MAVLink_message) -> bool:
        ok = m.target_system in (0, SYSTEM_ID) and m.target_component in (0, COMPONENT_ID)
        if not ok:
            self.counters["not_for_us"] += 1
        return ok

    def _dispatch(self, m: mav.MAVLink_message, addr: tuple[str, int], now: float) -> bool:
        mid = m.get_msgId()
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mid == mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
            if not self._for_us(m):
                return False
            if m.group_mlx != 0:
                return False
            return self._motor_command(m.controls[:8], now, src, addr)
        if mid == mav.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            return self._motor_command(m.controls[:8], now, src, addr)
        if mid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
            if self._for_us(m):
                self._command_long(m, addr)
        elif mid == mav.MAVLINK_MSG_ID_COMMAND_INT:
            if self._for_us(m):
                self.counters["unsupported_commands"] += 1
                self._ack(m, mav.MAV_RESULT_UNSUPPORTED, addr)
        elif mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._for_us(m):
                for i in range(len(self.params)):
                    self._param_value(i, addr)
        elif mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._for_us(m):
                index = m.param_index if m.param_index >= 0 else self.params.index(m.param_id)
                if index is not None:
                    self._param_value(index, addr)
        elif mid == mav.MAVLINK_MSG_ID_PARAM_SET:
            if self._for_us(m):
                self._param_set(m, addr)
        elif mid != mav.MAVLINK_MSG_ID_HEARTBEAT and getattr(m, "target_system", 0) not in (0, SYSTEM_ID):
            self.counters["not_for_us"] += 1
        return False

    def _take_command(self, src: Controller, now: float, addr: tuple[str, int]) -> bool:
        """Whether ``src`` may command the motors: it is the controller, or there is none
        (then it becomes the controller), or the controller has been silent too long."""
        ctrl = self.controller
        if ctrl == src:
            if addr != self._controller_addr:
                # the controller's ids from another address: a stranger forging them while
                # the controller flies, or the controller restarted on a new port (which
                # takes longer than ADDRESS_HANDOFF_S to start, while the old one is silent)
                if now - self._controller_heard <= ADDRESS_HANDOFF_S:
                    self.counters["motor_commands_refused"] += 1
                    return False
                self._record({"kind": "controller_moved", "system": src[0], "component": src[1],
                              "silent_s": round(now - self._controller_heard, 3)})
                self._log(f"ftc sitl: controller {src[0]}/{src[1]} now at {addr[0]}:{addr[1]}")
            self._controller_heard = now
            self._controller_addr = addr
            return True
        if ctrl is not None and now - self._controller_heard <= self.peer_timeout_s:
            self.counters["motor_commands_refused"] += 1
            return False
        if ctrl is not None:
            self._record({"kind": "controller_released", "system": ctrl[0], "component": ctrl[1],
                          "silent_s": round(now - self._controller_heard, 3)})
        self.controller = src
        self._controller_heard = now
        self._controller_addr = addr
        self._record({"kind": "controller", "system": src[0], "component": src[1]})
        self._log(f"ftc sitl: controller {src[0]}/{src[1]} at {addr[0]}:{addr[1]}")
        return True

    def _motor_command(self, controls, now: float, src: Controller = (0, 0),
                       addr: tuple[str, int] = ("", 0)) -> bool:
        if not self._take_command(src, now, addr):
            return False
        self.counters["motor_commands"] += 1
        self.plant.set_command(controls)
        self._last_command_wall = now
        if self._failsafe:
            self._failsafe = False
            self._record({"kind": "esc_failsafe_cleared"})
        if not self.lockstep:
            return False
        self._step()
        return True

    def _step(self) -> None:
        self.plant.advance(self.period_ns * 1e-9)
        if self.logs is not None:
            self.logs.sample(self.plant)
        self.publish_due()
        if self.plant.crashed and not self._crash_reported:
            self._crash_reported = True
            self.statustext(f"SITL: crashed ({self.plant.crash_reason}) at t={self.plant.t_s:.3f}s",
                            mav.MAV_SEVERITY_CRITICAL)

    def _ack(self, m, result: int, addr: tuple[str, int]) -> None:
        self._send(self._tx.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()), addr)

    def _command_long(self, m, addr: tuple[str, int]) -> None:
        if m.command == mav.MAV_CMD_INJECT_FAILURE:
            self._ack(m, self._inject(m, addr), addr)
        elif m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            sid, interval_us = _whole(m.param1), m.param2
            if sid is None or sid not in self.streams or math.isnan(interval_us):
                self._ack(m, mav.MAV_RESULT_DENIED, addr)
                return
            if interval_us < 0:
                ns = 0
            elif interval_us == 0:
                ns = self.streams[sid].default_ns
            elif math.isinf(interval_us):
                ns = 0
            else:
                ns = max(1, round(interval_us * 1e3))
            reason = self._starves(sid, ns, (m.get_srcSystem(), m.get_srcComponent()))
            if reason:
                self.counters["stream_changes_refused"] += 1
                self.statustext(f"SITL: {reason}", mav.MAV_SEVERITY_WARNING, addr)
                self._ack(m, mav.MAV_RESULT_DENIED, addr)
                return
            self._set_interval(sid, ns)
            self._ack(m, mav.MAV_RESULT_ACCEPTED, addr)
        elif m.command == mav.MAV_CMD_DO_PARACHUTE:
            self._ack(m, self._parachute(m, addr), addr)
        elif m.command == mav.MAV_CMD_REQUEST_MESSAGE:
            sid = _whole(m.param1)
            if sid is not None and sid in self.streams:
                self._ack(m, mav.MAV_RESULT_ACCEPTED, addr)
                for msg in self._encode(sid):
                    self._send(msg, addr)
            elif sid == mav.MAVLINK_MSG_ID_HEARTBEAT:
                self._ack(m, mav.MAV_RESULT_ACCEPTED, addr)
                self._heartbeat(addr)
            else:
                self._ack(m, mav.MAV_RESULT_DENIED, addr)
        else:
            self.counters["unsupported_commands"] += 1
            self._ack(m, mav.MAV_RESULT_UNSUPPORTED, addr)

    def _parachute(self, m, addr: tuple[str, int]) -> int:
        action = _whole(m.param1)
        if action in (mav.PARACHUTE_DISABLE, mav.PARACHUTE_ENABLE):
            return mav.MAV_RESULT_ACCEPTED
        if action != mav.PARACHUTE_RELEASE:
            return mav.MAV_RESULT_DENIED
        if (m.get_srcSystem(), m.get_srcComponent()) != self.controller or addr != self._controller_addr:
            self.statustext("SITL: parachute release refused: only the controller may release it",
                            mav.MAV_SEVERITY_WARNING, addr)
            return mav.MAV_RESULT_DENIED
        if m.confirmation > 0 and self.plant.parachute_released:
            return mav.MAV_RESULT_ACCEPTED   # a retransmission of the release
        ok, why = self.plant.release_parachute(source="mavlink")
        self.statustext(f"SITL: parachute {'released' if ok else 'not released: ' + why}",
                        mav.MAV_SEVERITY_CRITICAL if ok else mav.MAV_SEVERITY_WARNING)
        return mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED

    def _inject(self, m, addr: tuple[str, int]) -> int:
        if _whole(m.param1) != mav.FAILURE_UNIT_SYSTEM_MOTOR or _whole(m.param2) not in FAILURE_TYPES:
            self.counters["unsupported_commands"] += 1
            return mav.MAV_RESULT_UNSUPPORTED
        if not self.inject_enabled:
            self.statustext("SITL: fault injection disabled (SITL_INJECT_EN=0)", mav.MAV_SEVERITY_WARNING, addr)
            return mav.MAV_RESULT_DENIED
        kind = FAILURE_TYPES[int(m.param2)]
        motor = _whole(m.param3)
        if motor is None or not 0 <= motor <= 8:
            self.statustext(f"SITL: no motor {m.param3:g} (use 1-8, or 0 for all)",
                            mav.MAV_SEVERITY_WARNING, addr)
            return mav.MAV_RESULT_DENIED
        if motor == 0 and not self.allow_inject_all:
            self.statustext("SITL: instance 0 (all motors) needs --allow-inject-all",
                            mav.MAV_SEVERITY_WARNING, addr)
            return mav.MAV_RESULT_DENIED
        eff = None
        if kind == "partial":
            eff = float(m.param4)
            if not 0.0 <= eff <= 1.0:
                self.statustext(f"SITL: effectiveness {eff:g} not in [0, 1]", mav.MAV_SEVERITY_WARNING, addr)
                return mav.MAV_RESULT_DENIED
        p5, p6 = float(m.param5), float(m.param6)
        if math.isnan(p5):  # unused (MAVSDK sends NaN): now
            p5, p6 = 0.0, 0.0 if math.isnan(p6) else p6
        at_s = p5 + p6 if p5 > 0 else 0.0
        if not (math.isfinite(p5) and math.isfinite(p6) and math.isfinite(at_s)):
            self.statustext(f"SITL: no time {at_s:g} to apply the fault at", mav.MAV_SEVERITY_WARNING, addr)
            return mav.MAV_RESULT_DENIED
        key = (m.get_srcSystem(), m.get_srcComponent(), kind, motor, eff, at_s)
        if m.confirmation > 0 and key == self._last_inject_key:
            return mav.MAV_RESULT_ACCEPTED  # a retransmission of a command already applied
        self._last_inject_key = key
        self.counters["faults_accepted"] += 1
        later = at_s > 0.0 and round(at_s * 1e9) > round(self.plant.t_s * 1e9)
        for each in (range(1, 9) if motor == 0 else (motor,)):  # instance 0: all (MAVLink)
            if later:
                self.plant.schedule_fault(at_s, each, kind, eff, source="mavlink")
            else:
                self.plant.inject_fault(each, kind, eff, source="mavlink", requested_t_s=at_s or None)
        return mav.MAV_RESULT_ACCEPTED

    def _param_set(self, m, addr: tuple[str, int]) -> None:
        name = m.param_id
        index = self.params.index(name)
        if index is None:
            self.statustext(f"SITL: unknown parameter {name}", mav.MAV_SEVERITY_WARNING, addr)
            return
        if not math.isfinite(m.param_value):
            self.statustext(f"SITL: {name} needs a finite value", mav.MAV_SEVERITY_WARNING, addr)
            self._param_value(index, addr)
            return
        ctrl, src = self.controller, (m.get_srcSystem(), m.get_srcComponent())
        if name in CONTROLLER_PARAMS and ctrl is not None and src != ctrl:
            self.counters["param_sets_refused"] += 1
            self.statustext(f"SITL: refused: {name} is set by controller {ctrl[0]}/{ctrl[1]} only",
                            mav.MAV_SEVERITY_WARNING, addr)
            self._param_value(index, addr)
            return
        self._param_src = src  # the stream setters ask _starves on behalf of this sender
        try:
            ok = self.params.set(name, m.param_value)
        except ValueError as err:
            self.statustext(f"SITL: {err}", mav.MAV_SEVERITY_WARNING, addr)
        else:
            if not ok:
                self.statustext(f"SITL: parameter {name} is read-only", mav.MAV_SEVERITY_WARNING, addr)
        finally:
            self._param_src = None
        self._param_value(index, addr)

    def _record(self, record: dict) -> None:
        if self.logs is not None:
            self.logs.write({"t_s": round(self.plant.t_s, 6), **record})

    # ----- the loop ------------------------------------------------------------------
    def _housekeeping(self, now: float) -> None:
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            if self.peers:
                self._heartbeat()
        for addr, heard in list(self.peers.items()):
            if now - heard > self.peer_timeout_s and addr != self.remote:
                del self.peers[addr]
                self._heard.discard(addr)
                self.counters["peers_dropped"] += 1
        ctrl = self.controller
        if ctrl is not None and now - self._controller_heard > self.peer_timeout_s:
            self.controller = None
            self._record({"kind": "controller_released", "system": ctrl[0], "component": ctrl[1],
                          "silent_s": round(now - self._controller_heard, 3)})
        if (not self.lockstep and not self._failsafe and self._last_command_wall is not None
                and now - self._last_command_wall > self.command_timeout_s):
            self._failsafe = True
            self.plant.set_command(np.zeros(8))
            self._record({"kind": "esc_failsafe", "timeout_s": self.command_timeout_s})

    def _realtime_steps(self, now: float) -> float:
        """Advance the plant to the wall clock; return seconds until the next step is due."""
        target_ns = self._sim0_ns + round((now - self._wall0) * 1e9)
        sim_ns = round(self.plant.t_s * 1e9)
        steps = 0
        while sim_ns + self.period_ns <= target_ns and steps < 200:
            lag_ns = target_ns - (sim_ns + self.period_ns)  # how late this step runs
            if self._realtime_started:
                if lag_ns > self.max_lag_ns:
                    self.max_lag_ns = lag_ns
                if lag_ns > self.period_ns:
                    self.counters["late_steps"] += 1
            self._step()
            sim_ns = round(self.plant.t_s * 1e9)
            steps += 1
            if not self._realtime_started:
                # the first step loads the plant's compiled kernels (up to a second): the
                # wall-clock schedule starts after it, instead of racing to catch up
                self._realtime_started = True
                now = self._clock()
                self._wall0 = now - (sim_ns - self._sim0_ns) * 1e-9
                return self.period_ns * 1e-9
        if steps == 200:  # far behind (machine stalled): resynchronise instead of racing
            self._wall0 = now
            self._sim0_ns = sim_ns
        return max(0.0, (sim_ns + self.period_ns - target_ns) * 1e-9)

    def _done(self) -> bool:
        return self.stop_at_s is not None and self.plant.t_s >= self.stop_at_s - 1e-9

    def _over_budget(self, addr: tuple[str, int]) -> bool:
        """True if this datagram is over the realtime receive budget of the current control
        period (then it is dropped unparsed); the controller's datagrams never are."""
        if self.lockstep or addr == self._controller_addr:
            return False
        period = round(self.plant.t_s * 1e9) // self.period_ns
        if period != self._budget_period:
            self._budget_period = period
            self._budget_used = 0
        self._budget_used += 1
        if self._budget_used <= self.max_datagrams_per_period:
            return False
        self.counters["flood_dropped"] += 1
        return True

    def serve(self, should_stop: Callable[[], bool] = lambda: False) -> None:
        """Run until ``should_stop()`` is true (checked at least every 0.1 s) or ``stop_at_s``."""
        self._wall0 = self._clock()
        self._sim0_ns = round(self.plant.t_s * 1e9)
        if self.remote is not None:
            self._heartbeat(self.remote)  # udpout: announce ourselves to the one peer
            self._next_heartbeat = self._wall0 + 1.0
        timeout, current = 0.1, None
        stats = self.link_stats
        sock = self.sock
        if not isinstance(sock, socket.socket):
            raise TypeError(f"serve() reads from a UDP socket, not {type(sock).__name__}")
        while not should_stop() and not self._done():
            if not self.lockstep:
                timeout = min(0.1, self._realtime_steps(self._clock()))
            if timeout != current:
                current = timeout
                sock.settimeout(timeout if timeout > 0 else 0.0)
            got = recv_datagram(sock, stats)
            if got is not None:
                data, addr, _rx_ns = got
                if not self._over_budget(addr):
                    self.handle_datagram(data, addr)
            now = self._clock()
            if now >= self._next_housekeeping:
                self._next_housekeeping = now + 0.05
                self._housekeeping(now)
        self.stopped = True

    def summary(self) -> dict:
        """Counters, time and crash state, for the exit report."""
        med, p99 = self.roundtrip_stats_us()
        link = self.link_stats
        return {"t_s": round(self.plant.t_s, 6), **self.counters, "crashed": self.plant.crashed,
                "crash_reason": self.plant.crash_reason, "lockstep_step_median_us": round(med, 1),
                "lockstep_step_p99_us": round(p99, 1), "signed": self._signer is not None,
                "received": link.received, "sent": link.sent, "malformed": link.malformed,
                "unsigned": link.unsigned,
                "bad_signature": link.bad_signature, "replayed": link.replayed,
                "kernel_dropped": link.kernel_dropped, "max_lag_ms": round(self.max_lag_ns / 1e6, 3),
                "controller": list(self.controller) if self.controller else None}
