"""ArduPilot's JSON physics protocol, bytes in and out: the servo packet and the state reply.

The servo packet (``SIM_JSON.h``, ``servo_packet_16`` / ``servo_packet_32``) is
little-endian: magic (uint16), frame rate (uint16, Hz: ArduPilot's physics rate
truncated to an integer), frame count (uint32) and 16 PWM values (uint16, us); magic
:data:`MAGIC_32` carries 32 PWM values (ArduPilot's SERVO_32_ENABLE). The reply is one
JSON object with a newline before and after it, in the compact form ArduPilot's small
parser reads (``"key":value``, vectors ``[x,y,z]``: it skips exactly the two characters
``":`` after a key name): ``timestamp`` (s), ``imu.gyro`` (body rad/s),
``imu.accel_body`` (specific force, body FRD, m/s^2), ``position`` and ``velocity``
(NED, m and m/s) and ``quaternion`` [w, x, y, z] (body to NED). Without the leading
newline ArduPilot drops the first reply it receives.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["BAD_MAGIC", "BAD_SIZE", "MAGIC_16", "MAGIC_32", "PhysicsState", "ServoPacket", "decode_servo",
           "encode_reply", "encode_servo"]

MAGIC_16 = 18458
MAGIC_32 = 29569
_LAYOUTS = {MAGIC_16: struct.Struct("<HHI16H"), MAGIC_32: struct.Struct("<HHI32H")}
#: why :func:`decode_servo` refused a datagram (the names of the counters that count it)
BAD_SIZE = "bad_size"
BAD_MAGIC = "bad_magic"


@dataclass(frozen=True)
class ServoPacket:
    """One servo packet: ArduPilot's physics rate, its frame number and the outputs' PWM."""

    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]  # channel k (1-based) is pwm_us[k - 1]; 16 or 32 values


@dataclass(frozen=True)
class PhysicsState:
    """What the reply carries (SI units; body FRD, NED relative to the start)."""

    t_s: float
    gyro_rad_s: Sequence[float]
    accel_body_m_s2: Sequence[float]
    pos_ned_m: Sequence[float]
    vel_ned_m_s: Sequence[float]
    quat_wxyz: Sequence[float]


def decode_servo(data: bytes) -> ServoPacket | str:
    """The packet in ``data``, or why it is refused: :data:`BAD_MAGIC` (an unknown magic)
    or :data:`BAD_SIZE` (a known magic, another size; or too short to hold a magic)."""
    if len(data) < 2:
        return BAD_SIZE
    layout = _LAYOUTS.get(int.from_bytes(data[:2], "little"))
    if layout is None:
        return BAD_MAGIC
    if len(data) != layout.size:
        return BAD_SIZE
    _, rate_hz, count, *pwm = layout.unpack(data)
    return ServoPacket(rate_hz, count, tuple(pwm))


def encode_servo(frame_rate_hz: int, frame_count: int, pwm_us: Sequence[int], channels: int = 16) -> bytes:
    """A servo packet as ArduPilot sends it (``channels`` 16 or 32; missing values are 0).
    For scripted peers and tests."""
    magic = {16: MAGIC_16, 32: MAGIC_32}[channels]
    values = [int(v) for v in pwm_us][:channels]
    return _LAYOUTS[magic].pack(magic, frame_rate_hz, frame_count, *values, *[0] * (channels - len(values)))


def _floats(v: Sequence[float]) -> list[float]:
    return [float(x) for x in v]


def encode_reply(state: PhysicsState) -> bytes:
    """The reply ArduPilot reads: ``\\n{...}\\n`` in compact JSON."""
    body = {"timestamp": float(state.t_s),
            "imu": {"gyro": _floats(state.gyro_rad_s), "accel_body": _floats(state.accel_body_m_s2)},
            "position": _floats(state.pos_ned_m), "velocity": _floats(state.vel_ned_m_s),
            "quaternion": _floats(state.quat_wxyz)}
    return ("\n" + json.dumps(body, separators=(",", ":")) + "\n").encode()
