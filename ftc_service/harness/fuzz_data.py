"""Seeded fuzz datagrams for ``ftc bench fuzz`` and their offline replay.

:func:`make_datagrams` turns (target, seed, counts, key) into the same list of datagrams
every time: "random" ones (1-300 random bytes, a quarter starting with the MAVLink 2
magic 0xFD and an eighth with the MAVLink 1 magic 0xFE, so the parser gets past the
first byte) and "mutated" ones (real packets of the kinds the target receives, signed
on a signed link, then with bytes flipped, cut short, extended, ids changed, fields
overwritten with NaN / inf / huge values, with the CRC fixed or not).

Two rules keep a fuzz a fuzz and not an authenticated or impersonated attack:

- a signed packet is signed with a timestamp 120 s behind the wall clock, so even an
  intact one is a replay (and a signature the mutation breaks is a bad signature);
- on an unsigned SITL link no packet that passes its CRC carries the controller's
  (system, component) = (1, 191): a sender forging the controller's ids on an unsigned
  link cannot be told from it (docs/daemon.md, "The limit"); that is what signing is for.

:func:`replay_daemon` and :func:`replay_sitl` feed the datagrams, in order, through the
receive pipeline of the process they target, in this process: the link's frame parser
and verifier (a :class:`~ftc_link.transport.MemoryTransport` with the link's key), then
the daemon's own message handlers (:meth:`Daemon.on_vehicle_message`,
:meth:`GcsLink.on_gcs_message`, on a manual clock) or the SITL's
(:meth:`VehicleEndpoint.handle_datagram`, a controller attached, a fixed clock). The
counters they return are those that do not depend on the live clock or on what the
genuine traffic did; the others are not predicted (see :data:`DAEMON_PREDICTED`).
"""

from __future__ import annotations

import enum
import itertools
import math
import random
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from ftc_link.dialect import ACTUATOR_SLOTS, pack_esc_status
from ftc_link.framing import crc_valid, fix_crc
from ftc_link.signing import Signer
from ftc_link.wire import HEADER_LEN_V1, MAGIC_V1, MAGIC_V2, header_len, system_at

__all__ = ["Target", "CONTROLLER", "DAEMON_PREDICTED", "GCS_PREDICTED", "SITL_PREDICTED",
           "SIGNED_AGE_S", "FuzzSet", "Replay", "crc_valid", "fix_crc", "make_datagrams",
           "replay_daemon", "replay_sitl"]

CONTROLLER = (1, 191)  # the daemon's default system / component id
VEHICLE = (1, 1)
GCS = (255, 190)
SIGNED_AGE_S = 120.0  # signed fuzz packets are this old: a replay even when intact

#: Counters of the daemon's vehicle link an offline replay predicts (``stopped`` event keys).
DAEMON_PREDICTED = ("vehicle_received", "vehicle_malformed", "vehicle_unsigned", "vehicle_bad_signature",
                    "vehicle_replayed", "vehicle_foreign", "input_drops.angle_range",
                    "input_drops.gyro_range", "input_drops.rpm_range")
#: Counters of the daemon's GCS link an offline replay predicts.
GCS_PREDICTED = ("gcs_received", "gcs_malformed", "gcs_unsigned", "gcs_bad_signature", "gcs_replayed",
                 "gcs_foreign", "gcs_to_vehicle", "gcs_answered", "gcs_refused", "gcs_rate_requests")
#: Counters of the SITL's summary an offline replay predicts.
SITL_PREDICTED = ("received", "malformed", "unsigned", "bad_signature", "replayed", "bad_datagrams",
                  "not_for_us", "unsupported_commands", "motor_commands_refused",
                  "stream_changes_refused", "param_sets_refused", "faults_accepted", "handler_errors")


class Target(str, enum.Enum):
    """Which port a fuzz is sent to."""

    VEHICLE = "vehicle"  # the daemon's vehicle link (what the vehicle sends it)
    GCS = "gcs"          # the daemon's GCS link
    SITL = "sitl"        # the SITL's port (what a controller sends it)


@dataclass(frozen=True)
class FuzzSet:
    """One target's datagrams, in sending order, and how many of each kind."""

    target: Target
    datagrams: list[bytes]
    random: int
    mutated: int


# ------------------------------------------------------------------ templates
def _f(rng: random.Random, scale: float) -> float:
    return rng.uniform(-scale, scale)


def _vehicle_template(rng: random.Random, link: mav.MAVLink) -> bytes:
    kind = rng.randrange(4)
    if kind == 0:
        return link.attitude_encode(rng.getrandbits(32), _f(rng, 4), _f(rng, 2), _f(rng, 4),
                                    _f(rng, 50), _f(rng, 50), _f(rng, 50)).pack(link, rng.random() < 0.1)
    if kind == 1:
        return link.local_position_ned_encode(rng.getrandbits(32), *(_f(rng, 100) for _ in range(6))).pack(
            link, rng.random() < 0.1)
    if kind == 2:
        return pack_esc_status(link, rng.getrandbits(40) * 1e-6, rng.choice((0, 4, rng.randrange(256))),
                               [rng.randint(-1000, 12000) for _ in range(4)])
    return link.heartbeat_encode(mav.MAV_TYPE_GENERIC, mav.MAV_AUTOPILOT_GENERIC, 0, rng.getrandbits(2),
                                 mav.MAV_STATE_ACTIVE).pack(link, rng.random() < 0.1)


_SITL_PARAMS = (b"SITL_ATT_HZ", b"SITL_LPOS_HZ", b"SITL_ESC_HZ", b"SITL_IMU_HZ", b"SITL_CTRL_DT",
                b"SITL_CMD_TMO", b"SITL_PEER_TMO", b"SITL_INJECT_EN", b"SITL_TIME_S", b"NO_SUCH_PARAM")
_COMMANDS = (mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_CMD_INJECT_FAILURE, mav.MAV_CMD_REQUEST_MESSAGE,
             mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 31000)


def _command_template(rng: random.Random, link: mav.MAVLink) -> bytes:
    kind = rng.randrange(5)
    target = rng.choice(((1, 1), (1, 191), (0, 0), (7, 1)))
    if kind == 0:
        command = rng.choice(_COMMANDS)
        params = [rng.choice((0.0, 1.0, 30.0, 101.0, float(rng.randint(0, 9)), _f(rng, 1e6))) for _ in range(7)]
        return link.command_long_encode(*target, command, rng.randrange(3), *params).pack(link)
    if kind == 1:
        value = rng.choice((0.0, 1.0, 0.001, 1e-9, 200.0, -1.0, _f(rng, 1e4)))
        return link.param_set_encode(*target, rng.choice(_SITL_PARAMS), value,
                                     mav.MAV_PARAM_TYPE_REAL32).pack(link)
    if kind == 2:
        return link.set_actuator_control_target_encode(rng.getrandbits(40), rng.choice((0, 0, 1)), *target,
                                                       [rng.uniform(-1, 2) for _ in range(ACTUATOR_SLOTS)]).pack(link)
    if kind == 3:
        return link.hil_actuator_controls_encode(rng.getrandbits(40), [rng.uniform(-1, 2) for _ in range(16)],
                                                 0, 0).pack(link)
    return link.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(link)


def _template(target: Target, rng: random.Random) -> bytes:
    if target is Target.VEHICLE:
        ids = VEHICLE if rng.random() < 0.8 else (rng.randrange(256), rng.randrange(256))
    elif target is Target.GCS:
        ids = GCS if rng.random() < 0.8 else (rng.randrange(256), rng.randrange(256))
    else:
        ids = (42, 1) if rng.random() < 0.8 else (rng.randrange(2, 256), rng.randrange(256))
    link = mav.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
    link.seq = rng.randrange(256)
    return (_vehicle_template if target is Target.VEHICLE else _command_template)(rng, link)


# ------------------------------------------------------------------ mutations
_FLOATS = (math.nan, -math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 1e10, -1e10, 0.0)


def _mutate(packet: bytes, rng: random.Random) -> bytes:
    p = bytearray(packet)
    kind = rng.randrange(7)
    header = header_len(p) or HEADER_LEN_V1
    if kind == 0:  # flip 1-3 bytes anywhere, CRC left as it is
        for _ in range(rng.randint(1, 3)):
            p[rng.randrange(len(p))] ^= rng.randint(1, 255)
    elif kind == 1:  # flip payload bytes, CRC fixed
        for _ in range(rng.randint(1, 3)):
            if len(p) > header + 2:
                p[rng.randrange(header, len(p) - 2)] ^= rng.randint(1, 255)
        fix_crc(p)
    elif kind == 2:  # a field overwritten with NaN / inf / huge, CRC fixed
        if p[1] >= 4:
            at = header + 4 * rng.randrange(p[1] // 4)
            p[at:at + 4] = struct.pack("<f", rng.choice(_FLOATS))
        fix_crc(p)
    elif kind == 3:  # cut short
        del p[rng.randint(1, len(p) - 1):]
    elif kind == 4:  # extended by random bytes (sometimes a second magic)
        tail = bytearray(rng.randbytes(rng.randint(1, 40)))
        if rng.random() < 0.3:
            tail[0] = rng.choice((MAGIC_V2, MAGIC_V1))
        p += tail
    elif kind == 5:  # ids changed: sequence, system, component, message id or length
        field = rng.choice((2, 3, 4, 5) if p[0] == MAGIC_V1 else (4, 5, 6, 7, 1))
        p[field] = rng.randrange(256)
        if rng.random() < 0.5:
            fix_crc(p)
    # kind 6: intact (unsigned: well-formed with random values; signed: a replay)
    return bytes(p)


def _not_the_controller(packet: bytes) -> bytes:
    """On an unsigned SITL link: a packet that passes its CRC with the controller's ids
    gets another system id (forging the controller is not a fuzz; signing covers it)."""
    if not crc_valid(packet):
        return packet
    p = bytearray(packet)
    sys_at = system_at(p)
    if (p[sys_at], p[sys_at + 1]) != CONTROLLER:
        return packet
    p[sys_at] = 42
    fix_crc(p)
    return bytes(p)


def _random_datagram(rng: random.Random) -> bytes:
    data = bytearray(rng.randbytes(rng.randint(1, 300)))
    r = rng.random()
    if r < 0.25:
        data[0] = MAGIC_V2
    elif r < 0.375:
        data[0] = MAGIC_V1
    return bytes(data)


def make_datagrams(target: Target, seed: int, n_random: int, n_mutated: int, key: bytes | None,
                   now_s: float | None = None) -> FuzzSet:
    """The fuzz of one target, interleaved random / mutated in a seeded order.

    ``key`` is the link's signing key (None: unsigned link); on a signed link 80 % of
    the mutated packets are signed (``SIGNED_AGE_S`` behind ``now_s``) before they are
    mutated, the rest are sent unsigned. The datagrams depend on (target, seed, counts,
    key) and, for signed ones, on ``now_s`` (only in the timestamps).
    """
    rng = random.Random(f"{seed}:{target.value}")
    base_s = (time.time() if now_s is None else now_s) - SIGNED_AGE_S
    signer = Signer(key, link_id=rng.randrange(256), clock=lambda: base_s) if key is not None else None
    kinds = [True] * n_random + [False] * n_mutated
    rng.shuffle(kinds)
    out = []
    for is_random in kinds:
        if is_random:
            out.append(_random_datagram(rng))
            continue
        packet = _template(target, rng)
        if signer is not None and packet[0] == MAGIC_V2 and rng.random() < 0.8:
            packet = signer.sign_packet(packet)
        packet = _mutate(packet, rng)
        if target is Target.SITL and key is None:
            packet = _not_the_controller(packet)
        out.append(packet)
    return FuzzSet(target, out, n_random, n_mutated)


# ------------------------------------------------------------------ replay
@dataclass
class Replay:
    """What an offline replay predicts: counters, and the most any one datagram moved
    their sum (to bound what a kernel drop can hide)."""

    counters: dict[str, int]
    max_per_datagram: int


def _run(datagrams: list[bytes], feed: Callable[[bytes], None], read: Callable[[], dict[str, int]]) -> Replay:
    before = read()
    worst = 0
    for d in datagrams:
        feed(d)
        after = read()
        worst = max(worst, sum(abs(after[k] - before[k]) for k in after))
        before = after
    return Replay(before, worst)


def replay_daemon(vehicle: list[bytes], gcs: list[bytes], vehicle_key: bytes | None,
                  gcs_key: bytes | None) -> tuple[Replay, Replay]:
    """Replay the vehicle-port and GCS-port fuzz through a daemon built as ``ftc run``
    builds it (default settings), its links in memory with the same keys."""
    from ftc_link.transport import MemoryTransport, RxLimit, SourceLimiter
    from ftc_service.runtime.clock import ManualClock
    from ftc_service.runtime.config import DaemonSettings
    from ftc_service.runtime.daemon import Daemon, DaemonOptions
    from ftc_service.runtime.daemon_cli import build_core
    from ftc_service.runtime.vehicle_link import RELOCK_SILENCE_S, AddressLock

    settings = DaemonSettings()
    vlink, glink = MemoryTransport(vehicle_key), MemoryTransport(gcs_key)
    daemon = Daemon(build_core(settings), vlink, DaemonOptions.from_settings(settings), gcs=glink,
                    clock=ManualClock(), log=lambda line: None)
    daemon.link.catchup.stall_ns = 1 << 62  # offline nothing waits in a socket: never hold a backlog back
    # live, the vehicle's address is locked before the fuzz (from a socket of its own) arrives
    daemon.link.lock = AddressLock(("vehicle", 1), RELOCK_SILENCE_S, lambda line: None)
    gcs_link = daemon.gcs
    assert gcs_link is not None  # built with a GCS transport
    # the prediction is without the wall-clock limits: each datagram from a source of its
    # own, nothing forwarded held back (the live run's shortfall from them is counted)
    gcs_link.forward_limit = SourceLimiter(RxLimit(source_hz=1e12, source_burst=1 << 40))
    sources = itertools.count()

    def feed_vehicle(data: bytes) -> None:
        vlink.feed(data, ("fuzz", 1))
        while (m := vlink.recv_nowait()) is not None:
            daemon.on_vehicle_message(m)

    def read_vehicle() -> dict[str, int]:
        s, drops = vlink.stats, daemon.inputs.drops
        return {"vehicle_received": s.received, "vehicle_malformed": s.malformed,
                "vehicle_unsigned": s.unsigned, "vehicle_bad_signature": s.bad_signature,
                "vehicle_replayed": s.replayed, "vehicle_foreign": daemon.stats.foreign,
                **{f"input_drops.{k}": drops[k] for k in ("angle_range", "gyro_range", "rpm_range")}}

    def feed_gcs(data: bytes) -> None:
        glink.feed(data, ("replay", next(sources)))
        while (m := glink.recv_nowait()) is not None:
            gcs_link.on_gcs_message(m)

    def read_gcs() -> dict[str, int]:
        summary = gcs_link.summary()
        return {k: summary[k] for k in GCS_PREDICTED}

    return _run(vehicle, feed_vehicle, read_vehicle), _run(gcs, feed_gcs, read_gcs)


class _NullPort:
    """A socket stand-in for the SITL's sends (the replay only counts what it receives)."""

    def sendto(self, data: bytes, addr: tuple[str, int]) -> int:
        return len(data)

    def send(self, data: bytes) -> int:
        return len(data)


def replay_sitl(datagrams: list[bytes], key: bytes | None, *, esc_hz: float = 100.0,
                peer_timeout_s: float = 5.0) -> Replay:
    """Replay the SITL-port fuzz through a realtime :class:`VehicleEndpoint` with the
    controller (1, 191) attached and injection off (as ``ftc bench fuzz`` runs it)."""
    from sitl.endpoint import VehicleEndpoint
    from sitl.plant import Plant

    now = [0.0]
    ep = VehicleEndpoint(Plant("coax_octo_paper", seed=1), _NullPort(), lockstep=False, esc_hz=esc_hz,
                         peer_timeout_s=peer_timeout_s, inject_enabled=False, signing_key=key,
                         clock=lambda: now[0], log=lambda line: None)
    ep.seat.controller, ep.seat.heard_s = CONTROLLER, 0.0
    addr = ("127.0.0.1", 9)

    def read() -> dict[str, int]:  # the keys of ep.summary(), without its cost per datagram
        s, c = ep.link_stats, ep.counters
        link = {"received": s.received, "malformed": s.malformed, "unsigned": s.unsigned,
                "bad_signature": s.bad_signature, "replayed": s.replayed}
        return {k: link[k] if k in link else c[k] for k in SITL_PREDICTED}

    return _run(datagrams, lambda d: ep.handle_datagram(d, addr), read)
