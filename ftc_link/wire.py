"""The MAVLink frame layout: where a raw packet keeps its ids, its length and its CRC.

A MAVLink 2 frame is ``0xFD len incompat compat seq sys comp id0 id1 id2``, the payload
(``len`` bytes, trailing zeros cut), the CRC (2 bytes, little-endian) and, with
``incompat & 0x01``, a 13-byte signature; a MAVLink 1 frame is ``0xFE len seq sys comp
id``, the payload and the CRC. The CRC is X.25 (CRC-16/MCRF4XX) over every byte after
the magic up to the end of the payload, then the message's CRC_EXTRA.

Everything here reads raw bytes only; the CRC_EXTRA of a message id is
:func:`ftc_link.dialect.crc_extra`, whole-packet work (fixing a CRC, renumbering a
packet, packing with a sequence) is in :mod:`ftc_link.framing`.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

__all__ = ["MAGIC_V1", "MAGIC_V2", "HEADER_LEN_V1", "HEADER_LEN_V2", "CRC_LEN", "SIGNATURE_LEN",
           "IFLAG_SIGNED", "Header", "header", "header_len", "msg_id", "header_ids", "system_at",
           "crc_end", "frame_crc", "stored_crc", "crc_ok"]

MAGIC_V1 = mav.PROTOCOL_MARKER_V1  # 0xFE
MAGIC_V2 = mav.PROTOCOL_MARKER_V2  # 0xFD
HEADER_LEN_V1 = 6
HEADER_LEN_V2 = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = mav.MAVLINK_IFLAG_SIGNED


@dataclass(frozen=True, slots=True)
class Header:
    """The header of one raw frame (MAVLink 1 frames have no flags: both 0)."""

    version: int          # 1 or 2
    length: int           # payload bytes on the wire
    incompat_flags: int
    compat_flags: int
    seq: int
    system: int
    component: int
    msg_id: int

    @property
    def signed(self) -> bool:
        return bool(self.incompat_flags & IFLAG_SIGNED)

    @property
    def header_len(self) -> int:
        return HEADER_LEN_V2 if self.version == 2 else HEADER_LEN_V1

    @property
    def frame_len(self) -> int:
        """Bytes of the whole frame: header, payload, CRC and signature (if signed)."""
        return self.header_len + self.length + CRC_LEN + (SIGNATURE_LEN if self.signed else 0)


def header_len(buf: bytes | bytearray) -> int | None:
    """10 for a MAVLink 2 magic at ``buf[0]``, 6 for a MAVLink 1 one, None otherwise (or empty)."""
    if not buf:
        return None
    if buf[0] == MAGIC_V2:
        return HEADER_LEN_V2
    return HEADER_LEN_V1 if buf[0] == MAGIC_V1 else None


def header(buf: bytes | bytearray) -> Header | None:
    """The header of the frame at the start of ``buf``; None if ``buf`` does not start
    with a MAVLink magic or is shorter than its header."""
    size = header_len(buf)
    if size is None or len(buf) < size:
        return None
    if size == HEADER_LEN_V2:
        return Header(2, buf[1], buf[2], buf[3], buf[4], buf[5], buf[6], buf[7] | (buf[8] << 8) | (buf[9] << 16))
    return Header(1, buf[1], 0, 0, buf[2], buf[3], buf[4], buf[5])


def msg_id(buf: bytes | bytearray) -> int | None:
    """The message id of the frame at the start of ``buf``; None as for :func:`header`."""
    size = header_len(buf)
    if size is None or len(buf) < size:
        return None
    return buf[7] | (buf[8] << 8) | (buf[9] << 16) if size == HEADER_LEN_V2 else buf[5]


def header_ids(buf: bytes | bytearray) -> tuple[int, int, int]:
    """(msg id, source system, source component) of a raw MAVLink 1 or 2 packet whose
    header is whole (unchecked: the fast form for packets a parser already accepted)."""
    if buf[0] == MAGIC_V2:
        return buf[7] | (buf[8] << 8) | (buf[9] << 16), buf[5], buf[6]
    return buf[5], buf[3], buf[4]


def system_at(buf: bytes | bytearray) -> int:
    """Index of the source system id (the component id follows): 5 in MAVLink 2, else 3."""
    return 5 if buf[0] == MAGIC_V2 else 3


def crc_end(buf: bytes | bytearray) -> int | None:
    """Index of the CRC of the frame at the start of ``buf`` (header + payload length);
    None if ``buf`` does not start with a MAVLink magic or ends before the CRC's end."""
    size = header_len(buf)
    if size is None or len(buf) < 2:
        return None
    end = size + buf[1]
    return end if len(buf) >= end + CRC_LEN else None


def frame_crc(buf: bytes | bytearray, end: int, crc_extra: int) -> int:
    """The CRC a frame whose payload ends at ``end`` must carry (X.25 of ``buf[1:end]``,
    then ``crc_extra``)."""
    crc = mav.x25crc(bytes(buf[1:end]))
    crc.accumulate(bytes((crc_extra,)))
    return int(crc.crc)


def stored_crc(buf: bytes | bytearray, end: int) -> int:
    """The CRC the frame carries at ``end`` (little-endian)."""
    return buf[end] | (buf[end + 1] << 8)


def crc_ok(buf: bytes | bytearray, crc_extra: int) -> bool:
    """True if the raw MAVLink 2 packet ``buf`` (signed or not) is exactly one whole frame
    and its CRC matches ``crc_extra``."""
    if len(buf) < 12 or buf[0] != MAGIC_V2:
        return False
    length = buf[1]
    signed = SIGNATURE_LEN if buf[2] & IFLAG_SIGNED else 0
    if len(buf) != HEADER_LEN_V2 + length + CRC_LEN + signed:
        return False
    end = HEADER_LEN_V2 + length
    return frame_crc(buf, end, crc_extra) == stored_crc(buf, end)
