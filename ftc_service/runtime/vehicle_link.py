"""The vehicle link: decode, identity on every message, the telemetry streams.

:class:`VehicleLink` logs each message from the vehicle, answers the daemon's own
parameters (PARAM_* addressed to it, from any sender), and drops everything else not
sent by the vehicle it holds to; each drop is counted foreign (``vehicle_foreign``, per
reason in ``vehicle_foreign_by_reason``), neither relayed to the GCS nor flown on:

- ``system``, ``component``: not the configured vehicle's (system, component);
- ``mavlink1`` (unsigned link): a MAVLink 1 frame. The SITL, ArduPilot and PX4 speak
  MAVLink 2 to a MAVLink 2 peer, and the daemon sends MAVLink 2 only, so a MAVLink 1
  frame with the vehicle's ids is someone else (on a signed link it is unsigned, dropped
  by the link already);
- ``address`` (unsigned link): the right ids from another source address than the one
  the link holds to (:class:`AddressLock`): on ``udpout`` the configured peer (the
  kernel already delivers nothing else), on ``udpin`` the first address heard with the
  vehicle's ids. The lock moves only once the locked address has sent nothing with the
  vehicle's ids for :data:`RELOCK_SILENCE_S` (a vehicle restarted from a new port);
  on ``udpout`` it never moves. A signed link holds to the key, not the address.

The vehicle's messages go to the GCS relay (the telemetry tap) and to their stream;
after a stall of the loop the telemetry is held first (:mod:`ftc_service.runtime.catchup`).

:class:`Streams` decodes the streams through the input gate
(:class:`ftc_service.runtime.inputs.InputGate`): LOCAL_POSITION_NED and ESC_STATUS (or
ArduPilot's ESC_TELEMETRY) into the core, HEARTBEAT for the vehicle's lockstep flag,
GPS_GLOBAL_ORIGIN for the ground-station pilot, and ATTITUDE, checked, to the control
loop, which steps a period on it. A value that is not finite is malformed; an ATTITUDE
not newer than the last one is stale.
"""

from __future__ import annotations

__all__ = ["AddressLock", "FOREIGN_REASONS", "LOCKSTEP_VOTES", "PARAM_MESSAGE_IDS", "RELOCK_SILENCE_S",
           "Streams", "VehicleLink"]

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from ftc_link.dialect import decode_esc_telemetry
from ftc_link.framing import is_display_only
from ftc_link.geo import GeoOrigin
from ftc_link.transport import Transport
from ftc_link.wire import MAGIC_V1
from ftc_service.control.telemetry import AttitudeSample
from ftc_service.runtime import codec
from ftc_service.runtime.backlog import TELEMETRY_KINDS
from ftc_service.runtime.catchup import CatchUp
from ftc_service.runtime.clock import ClockVerdict, VehicleClock, WallClock
from ftc_service.runtime.inputs import InputGate
from ftc_service.runtime.options import Core, DaemonOptions
from ftc_service.runtime.reporting import DaemonStats, Reporter

if TYPE_CHECKING:  # built by the daemon (GCS code is not imported at start-up)
    from ftc_service.gcs.server import ParamServer

#: Consecutive vehicle HEARTBEATs with the other lockstep flag before the clock follows it.
LOCKSTEP_VOTES = 3
#: PARAM_REQUEST_READ, PARAM_REQUEST_LIST, PARAM_SET: addressed to the daemon, answered by it
PARAM_MESSAGE_IDS = frozenset({mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
                               mavlink.MAVLINK_MSG_ID_PARAM_SET})

#: Why a packet on the vehicle link was foreign (keys of ``vehicle_foreign_by_reason``).
FOREIGN_REASONS = ("system", "component", "mavlink1", "address")
#: Wall time (s) the locked address must have been silent before another may take the
#: lock on an unsigned ``udpin`` link: four telemetry timeouts (the daemon has long
#: stopped commanding by then), shorter than a vehicle's reboot.
RELOCK_SILENCE_S = 2.0

#: An ATTITUDE the gate accepted: (message, clock verdict, sample) to the control loop.
AttitudeSink = Callable[[mavlink.MAVLink_attitude_message, ClockVerdict, AttitudeSample], None]


class Streams:
    """The vehicle's telemetry through the input gate into the core (module docstring).

    Parameters
    ----------
    core:
        The control core.
    gate:
        The input checks and the guarded vehicle clock.
    wall:
        The daemon's wall clock; the transports' receive stamps are host time, so they
        are used with the host's clock only (``rx_stamps``).
    transport, stats:
        Where malformed messages and stale ATTITUDEs are counted.
    vehicle_component_id:
        The component whose HEARTBEAT carries the lockstep flag.
    on_attitude:
        The control loop's period.
    log:
        Where progress lines go.

    ``set_origin`` takes the vehicle's GPS origin (the GCS pilot's), None without a GCS.
    """

    def __init__(self, core: Core, gate: InputGate, wall: WallClock, rx_stamps: bool, transport: Transport,
                 stats: DaemonStats, vehicle_component_id: int, on_attitude: AttitudeSink,
                 log: Callable[[str], None]) -> None:
        self.core = core
        self.gate = gate
        self.wall = wall
        self.rx_stamps = rx_stamps
        self.transport = transport
        self.stats = stats
        self.vehicle_component_id = vehicle_component_id
        self.on_attitude = on_attitude
        self.log = log
        self.set_origin: Callable[[GeoOrigin], None] | None = None
        self._esc = codec.EscAssembler(core.airframe.n_motors)
        self._esc_status_seen = False
        self._vehicle_seen = False
        self._lockstep_votes = 0

    @property
    def clock(self) -> VehicleClock:
        return self.gate.clock

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        """Message type -> handler, for the messages the daemon reads."""
        return {
            "ATTITUDE": self.attitude,
            "LOCAL_POSITION_NED": self.position,
            "ESC_STATUS": self.esc_status,
            f"UNKNOWN_{codec.MSG_ID_ESC_STATUS}": self.esc_status,
            "HEARTBEAT": self.heartbeat,
            "GPS_GLOBAL_ORIGIN": self.gps_origin,
            "UNKNOWN_11030": self.esc_telemetry,
            "UNKNOWN_11031": self.esc_telemetry,
        }

    def wall_s(self, msg: mavlink.MAVLink_message) -> float:
        """Arrival time of a message on the wall clock the vehicle clock is predicted with:
        the transport's receive stamp when it has one (a backlog keeps its arrival
        times), else the daemon's wall clock."""
        rx_ns = getattr(msg, "_ftc_rx_ns", 0)
        return rx_ns * 1e-9 if rx_ns and self.rx_stamps else self.wall.monotonic()

    def _finite(self, *values: float) -> bool:
        """True if all are finite; otherwise the message is counted as malformed."""
        if all(map(math.isfinite, values)):
            return True
        self.transport.stats.malformed += 1
        return False

    def heartbeat(self, msg: mavlink.MAVLink_heartbeat_message) -> None:
        if msg.get_srcComponent() != self.vehicle_component_id or is_display_only(msg):
            # (an unsigned HEARTBEAT on a signed link is for display: it proves nothing, so it
            # neither finds the vehicle nor votes on the lockstep flag)
            return
        # the SITL's lockstep flag (custom_mode bit 0); other autopilots (ArduPilot, PX4) put
        # their flight mode in custom_mode, and a real vehicle is never in lockstep
        lockstep = msg.autopilot == mavlink.MAV_AUTOPILOT_GENERIC and bool(msg.custom_mode & 1)
        clock = self.clock
        if not self._vehicle_seen:
            self._vehicle_seen = True
            clock.lockstep = lockstep
            self.log(f"vehicle {msg.get_srcSystem()}/{msg.get_srcComponent()} found "
                     f"(MAV_TYPE {msg.type}, {'lockstep' if lockstep else 'realtime'})")
        elif lockstep != clock.lockstep:
            # one forged HEARTBEAT must not change how the clock is predicted
            self._lockstep_votes += 1
            if self._lockstep_votes >= LOCKSTEP_VOTES:
                clock.lockstep = lockstep
                self._lockstep_votes = 0
        else:
            self._lockstep_votes = 0

    def position(self, msg: mavlink.MAVLink_local_position_ned_message) -> None:
        if not self._finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
            return
        sample = self.gate.position(codec.position_sample(msg), self.wall_s(msg))
        if sample is not None:
            self.core.on_position(sample)

    def esc_status(self, msg: mavlink.MAVLink_message) -> None:
        status = codec.decode_esc_status(msg)
        if status is None:
            self.transport.stats.malformed += 1
            return
        self._esc_status_seen = True
        self._take_esc(status, msg)

    def esc_telemetry(self, msg: mavlink.MAVLink_message) -> None:
        """ArduPilot's ESC_TELEMETRY_1_TO_4 / 5_TO_8: rpm for the ESC channel when the
        vehicle sends no ESC_STATUS (which carries its own time stamp). It carries no time:
        it is stamped with the vehicle time of the last ATTITUDE."""
        if self._esc_status_seen:
            return
        tel = decode_esc_telemetry(msg)
        if tel is None:
            self.transport.stats.malformed += 1
            return
        t_s = self.clock.now_s
        if t_s is None:
            return
        self._take_esc(codec.EscStatus(t_s, tel.index, tel.rpm, tel.src_system, tel.src_component,
                                       tel.current_a), msg)

    def gps_origin(self, msg: mavlink.MAVLink_gps_global_origin_message) -> None:
        """The vehicle's GPS origin anchors the ground station's global targets."""
        if self.set_origin is None:
            return
        try:
            origin = GeoOrigin(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        except ValueError:
            self.transport.stats.malformed += 1
            return
        self.set_origin(origin)

    def _take_esc(self, status: codec.EscStatus, msg: mavlink.MAVLink_message) -> None:
        if not self.gate.esc_half(status.t_s, status.index, status.rpm, self.wall_s(msg), status.current_a):
            return
        sample = self._esc.add(status)
        if sample is not None and self.gate.esc(sample):
            self.core.on_esc(sample)

    def attitude(self, msg: mavlink.MAVLink_attitude_message) -> None:
        """A checked ATTITUDE to the control loop; quarantined and stale ones stop here."""
        if not self._finite(msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed):
            return
        verdict, sample = self.gate.attitude(codec.attitude_sample(msg), self.wall_s(msg))
        if verdict is None or verdict is ClockVerdict.QUARANTINED:
            return
        if verdict is ClockVerdict.STALE:
            # a repeat, a replay or a late one: stepping it would fly a made-up period (in
            # lockstep the extra command would advance the vehicle once more)
            self.stats.stale += 1
            return
        self.on_attitude(msg, verdict, sample)


class AddressLock:
    """The source address an unsigned vehicle link holds to (module docstring).

    Parameters
    ----------
    fixed:
        The ``udpout`` peer (the lock never moves), or None: the first address heard locks.
    relock_silence_s:
        How long the locked address must have been silent before another takes the lock.
    log:
        Where a lock taken or moved is said.
    """

    def __init__(self, fixed: object | None, relock_silence_s: float, log: Callable[[str], None]) -> None:
        self.address = fixed
        self.fixed = fixed is not None
        self.relock_ns = round(relock_silence_s * 1e9)
        self.log = log
        self.relocks = 0
        self._heard_ns = 0

    def admit(self, source: object, now_ns: int) -> bool:
        """True if a packet with the vehicle's ids from ``source`` is the vehicle's.
        A source of None (a serial line) has no address to hold to."""
        if source is None or source == self.address:
            self._heard_ns = now_ns
            return True
        if self.address is None or (not self.fixed and now_ns - self._heard_ns > self.relock_ns):
            if self.address is not None:
                self.relocks += 1
                self.log(f"vehicle address {self.address} silent {(now_ns - self._heard_ns) * 1e-9:.1f} s: "
                         f"now {source}")
            self.address = source
            self._heard_ns = now_ns
            return True
        return False


class VehicleLink:
    """Identity, logging and dispatch of everything the vehicle link receives.

    Parameters
    ----------
    transport:
        The vehicle link.
    options:
        The daemon's ids and the vehicle's (system, component).
    reporter:
        The flight log every message goes to.
    streams:
        The telemetry streams (their handlers).
    catchup:
        The stall detector; held messages come back through :meth:`dispatch`.
    on_error:
        An exception inside a handler (the loop reports it, nothing received ends it).

    ``params`` answers the daemon's parameters; ``relay`` is the GCS relay's tap (None
    without a GCS link).
    """

    def __init__(self, transport: Transport, options: DaemonOptions, reporter: Reporter, streams: Streams,
                 catchup: CatchUp, on_error: Callable[[Exception], None]) -> None:
        self.transport = transport
        self.options = options
        self.reporter = reporter
        self.streams = streams
        self.catchup = catchup
        self.on_error = on_error
        self.params: ParamServer | None = None
        self.relay: Callable[[bytes | bytearray], None] | None = None
        self._handlers = streams.handlers()
        self.signed = bool(getattr(transport, "signed", False))
        self.lock = AddressLock(getattr(transport, "remote", None), RELOCK_SILENCE_S, streams.log)
        self.foreign_by_reason = dict.fromkeys(FOREIGN_REASONS, 0)

    def dispatch(self, kind: str, msg: Any) -> None:
        """Hand one message to its stream's handler (a held one after a stall)."""
        self._handlers[kind](msg)

    def add_handler(self, kind: str, handler: Callable[[Any], None]) -> None:
        """Also read the vehicle's ``kind`` messages (the hot standby: the seat's COMMAND_ACK)."""
        self._handlers[kind] = handler

    async def run(self) -> None:
        """Handle what the vehicle sends until the link closes."""
        recv = self.transport.recv
        handle = self.on_message
        while True:
            handle(await recv())

    def on_message(self, msg: mavlink.MAVLink_message) -> None:
        """Log, check the sender of, relay and dispatch one message from the vehicle link."""
        buf = msg.get_msgbuf()
        self.reporter.log_packet(buf)
        msg_id, system, component = codec.header_ids(buf)
        opts = self.options
        if msg_id in PARAM_MESSAGE_IDS and self._for_service(msg):
            try:  # the daemon's own parameters, asked for through the vehicle (any system)
                assert self.params is not None
                self.params.handle(msg)
            except Exception:  # nothing received may end the loop
                self.transport.stats.malformed += 1
            return
        reason = self._foreign(msg, buf, system, component)
        if reason is not None:
            self.streams.stats.foreign += 1
            self.foreign_by_reason[reason] += 1
            return
        if self.relay is not None:
            self.relay(buf)
        kind = msg.get_type()
        handler = self._handlers.get(kind)
        if handler is None:
            return
        now_ns = time.perf_counter_ns()
        catchup = self.catchup
        try:
            held = False
            if kind in TELEMETRY_KINDS:
                held = catchup.holds(kind, msg, now_ns)
                # (telemetry only: a HEARTBEAT or an ACK read first after a pause must not
                # shorten the stall the next telemetry measures)
                catchup.last_active_ns = now_ns
            if not held:
                handler(msg)
        except Exception as err:  # nothing received may end the loop
            self.on_error(err)

    def _foreign(self, msg: mavlink.MAVLink_message, buf: bytes | bytearray, system: int,
                 component: int) -> str | None:
        """Why a packet is not the vehicle's (a key of :data:`FOREIGN_REASONS`), or None."""
        opts = self.options
        if system != opts.vehicle_system_id:
            return "system"
        if component != opts.vehicle_component_id:
            return "component"
        if self.signed:
            return None
        if buf[0] == MAGIC_V1:
            return "mavlink1"
        now_ns = getattr(msg, "_ftc_rx_ns", 0) or time.perf_counter_ns()
        return None if self.lock.admit(getattr(msg, "_ftc_src", None), now_ns) else "address"

    def _for_service(self, msg: mavlink.MAVLink_message) -> bool:
        opts = self.options
        return (getattr(msg, "target_system", -1) == opts.system_id
                and getattr(msg, "target_component", -1) == opts.component_id)
