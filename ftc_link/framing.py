"""Bytes in -> verified MAVLink messages out, with every drop counted.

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

from ftc_link.dialect import EXTRA_CRC, crc_ok, header_ids
from ftc_link.signing import Verdict, Verifier

__all__ = ["LinkStats", "FrameParser", "is_display_only"]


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
