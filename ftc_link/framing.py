"""Bytes in -> verified MAVLink messages out, with every drop counted; messages in ->
numbered (and signed) packets out; raw packets checked, fixed and renumbered.

Sending: :class:`Packer` (or :func:`pack_next` for code that keeps its own pymavlink
``MAVLink`` object) packs a message with its identity's next sequence number, then
signs it; :func:`renumber` gives a received packet another identity's next sequence
number (a relay speaking as one component); :func:`fix_crc` / :func:`crc_valid` work on
raw frames whose CRC_EXTRA :func:`ftc_link.dialect.crc_extra` knows. The byte layout
is :mod:`ftc_link.wire`.

:class:`FrameParser` is the receive half of every link (UDP, serial, memory, and the
SITL's socket loop): pymavlink's parser (MAVLink 2, common dialect, robust mode), then

- a message id the dialect does not know is malformed (its CRC cannot be checked),
  except the ids :mod:`ftc_link.dialect` adds (ESC_STATUS), whose CRC is checked here;
- with a signing key, each message goes through the :class:`~ftc_link.signing.Verifier`:
  unsigned, badly signed and replayed messages are dropped and counted apart, except an
  unsigned HEARTBEAT, which is passed on marked ``msg._ftc_unsigned = True`` (display
  only: consumers must not act on it).

Each message handed out carries ``msg._ftc_rx_ns``, the ``time.perf_counter_ns()`` of
its arrival.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from ftc_link.dialect import EXTRA_CRC, crc_extra, crc_ok, header_ids
from ftc_link.signing import Signer, Verdict, Verifier
from ftc_link.wire import HEADER_LEN_V2, IFLAG_SIGNED, crc_end, frame_crc, msg_id

__all__ = ["LinkStats", "FrameParser", "is_display_only", "Packer", "pack_next", "renumber", "fix_crc",
           "crc_valid"]


@dataclass(slots=True)
class LinkStats:
    """Counters of one link (packets are MAVLink messages, datagrams are UDP payloads)."""

    received: int = 0  # good messages handed out
    sent: int = 0  # packets handed to the OS (one per peer)
    malformed: int = 0  # not MAVLink, bad CRC, cut short, unknown message id
    unsent: int = 0  # sends dropped: no peer known yet (udpin), the OS refused
    unsigned: int = 0  # with a key: unsigned messages dropped (HEARTBEAT excepted)
    bad_signature: int = 0  # with a key: wrong signature
    replayed: int = 0  # with a key: good signature, timestamp not newer than the stream's
    kernel_dropped: int = 0  # datagrams the kernel dropped, socket buffer full (SO_RXQ_OVFL)
    display_only: int = 0  # unsigned HEARTBEATs passed on for display on a signed link
    source_limited: int = 0  # datagrams over their source's rate, dropped unparsed (RxLimit)
    queue_dropped: int = 0  # messages the full receive queue had no room for (RxLimit)


def is_display_only(msg: mav.MAVLink_message) -> bool:
    """True for a message a signed link passed on for display only (unsigned HEARTBEAT)."""
    return getattr(msg, "_ftc_unsigned", False)


class FrameParser:
    """Parse what a link receives into verified messages.

    Parameters
    ----------
    stats
        The counters to update.
    verifier
        The link's signature verifier, or None for an unsigned link (everything passes).
    stream
        False (datagrams): a frame cut short at the end of a datagram is malformed and
        dropped. True (a serial byte stream): it is kept for the next bytes.
    """

    def __init__(self, stats: LinkStats, verifier: Verifier | None = None, *, stream: bool = False) -> None:
        self.stats = stats
        self.verifier = verifier
        self._stream = stream
        self._parser = mav.MAVLink(None)
        self._parser.robust_parsing = True

    def _reset(self) -> None:
        parser = self._parser
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mav.HEADER_LEN_V1 + 2

    def parse(self, data: bytes, rx_ns: int | None = None) -> list[mav.MAVLink_message]:
        """The accepted messages of ``data``; everything else is counted."""
        stats = self.stats
        parser = self._parser
        try:
            msgs = parser.parse_buffer(data)
        except Exception:  # pymavlink raises a few odd types on hostile input
            msgs = None
            stats.malformed += 1
            self._reset()
        if not self._stream and parser.buf_len():  # a datagram ended inside a message
            self._reset()
            stats.malformed += 1
        if not msgs:
            return []
        now_ns = time.perf_counter_ns() if rx_ns is None else rx_ns
        verifier = self.verifier
        out = []
        for m in msgs:
            if isinstance(m, mav.MAVLink_unknown):  # (a subclass of MAVLink_bad_data)
                crc_extra = EXTRA_CRC.get(header_ids(m.get_msgbuf())[0])  # get_msgId() is -2
                if crc_extra is None or not crc_ok(m.get_msgbuf(), crc_extra):
                    stats.malformed += 1
                    continue
            elif isinstance(m, mav.MAVLink_bad_data):
                stats.malformed += 1
                continue
            if verifier is not None:
                verdict = verifier.check(m.get_msgbuf())
                if verdict is not Verdict.OK:
                    if verdict is Verdict.UNSIGNED:
                        if m.get_msgId() == mav.MAVLINK_MSG_ID_HEARTBEAT:
                            m._ftc_unsigned = True
                            stats.display_only += 1
                        else:
                            stats.unsigned += 1
                            continue
                    elif verdict is Verdict.BAD_SIGNATURE:
                        stats.bad_signature += 1
                        continue
                    else:
                        stats.replayed += 1
                        continue
            m._ftc_rx_ns = now_ns
            out.append(m)
        stats.received += len(out)
        return out


def pack_next(link: mav.MAVLink, msg: mav.MAVLink_message, force_mavlink1: bool = False) -> bytes:
    """``msg`` packed by ``link`` (its ids, its sequence number), then ``link``'s sequence
    number moved on (0-255, wrapping), as pymavlink's ``MAVLink.send`` does."""
    buf: bytes = msg.pack(link, force_mavlink1=force_mavlink1)
    link.seq = (link.seq + 1) % 256
    return buf


class Packer:
    """Packs messages as one MAVLink identity: each with the next sequence number, then
    signed if there is a signer.

    Parameters
    ----------
    system, component
        The identity (the packets' source ids).
    signer
        Signs every packet (:class:`~ftc_link.signing.Signer`), or None: unsigned.
    numbered
        False: every packet keeps sequence number ``seq`` (the SITL vehicle has always
        sent 0; a one-off packet of a fuzz set its own).
    seq
        The first sequence number.
    """

    def __init__(self, system: int, component: int, signer: Signer | None = None, *,
                 numbered: bool = True, seq: int = 0) -> None:
        self.mav = mav.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.seq = seq
        self.signer = signer
        self.numbered = numbered

    def pack(self, msg: mav.MAVLink_message, force_mavlink1: bool = False) -> bytes:
        """One packet of ``msg`` (signed with the signer, MAVLink 2 only)."""
        if self.numbered:
            buf = pack_next(self.mav, msg, force_mavlink1)
        else:
            buf = bytes(msg.pack(self.mav, force_mavlink1=force_mavlink1))
        if self.signer is not None and not force_mavlink1:
            buf = self.signer.sign_packet(buf)
        return buf


def renumber(packet: bytes | bytearray, link: mav.MAVLink) -> bytes | bytearray:
    """MAVLink 2 ``packet`` with ``link``'s next sequence number, its signature dropped,
    its CRC recomputed; a packet whose CRC_EXTRA is unknown is returned unchanged."""
    extra = crc_extra(header_ids(packet)[0])
    if extra is None:
        return packet
    end = HEADER_LEN_V2 + packet[1]
    out = bytearray(packet[:end])
    out[2] &= ~IFLAG_SIGNED & 0xFF
    out[4] = link.seq
    link.seq = (link.seq + 1) % 256
    crc = frame_crc(out, end, extra)
    out += bytes((crc & 0xFF, crc >> 8))
    return out


def fix_crc(packet: bytearray) -> bool:
    """Recompute the CRC of the MAVLink 1/2 frame at the start of ``packet`` in place;
    False (nothing changed) if there is no whole frame or its message id is unknown."""
    end = crc_end(packet)
    mid = msg_id(packet) if end is not None else None
    extra = crc_extra(mid) if mid is not None else None
    if end is None or extra is None:
        return False
    crc = frame_crc(packet, end, extra)
    packet[end:end + 2] = bytes((crc & 0xFF, crc >> 8))
    return True


def crc_valid(packet: bytes | bytearray) -> bool:
    """True if ``packet`` starts with a whole frame whose CRC is right."""
    fixed = bytearray(packet)
    return fix_crc(fixed) and fixed == bytearray(packet)
