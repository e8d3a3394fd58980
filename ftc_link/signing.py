"""MAVLink 2 message signing: key files, a signer for outgoing packets and a verifier
for incoming ones.

Key convention (the one of MAVProxy's ``signing key WORD``): a passphrase, one ASCII
word, on the first line of a file (surrounding whitespace stripped); the 32-byte secret
is SHA-256 of its ASCII bytes.

A signed packet carries 13 more bytes: link id (1), timestamp (6, little endian, units
of 10 us since 2015-01-01 00:00 UTC) and the signature, the first 6 bytes of
SHA-256(secret + the packet up to and including the timestamp).

The :class:`Verifier` checks the signature **before** it looks at the timestamp, so a
forged packet (any timestamp, even far in the future) cannot move a stream's
timestamp and lock its real sender out; pymavlink's own ``check_signature`` records
the timestamp first. It also tells a replay (good signature, timestamp not newer than
the stream's last) from a bad signature.

Outgoing timestamps (:class:`Signer`) are ``max(now, last used + 1)`` with *now* the
wall clock in 10 us units: monotonic within a run, and across a restart as long as the
wall clock is not stepped back and the previous run did not send faster than one
packet per 10 us on average (it would then have run ahead of the wall clock by its
excess; the lead is reported as ``lead_s``). Nothing is persisted.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import secrets
import struct
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from ftc_link.errors import LinkConfigError

__all__ = ["EPOCH_2015_S", "SIGNATURE_LEN", "NEW_STREAM_WINDOW", "Verdict", "passphrase_key",
           "load_key_file", "write_key_file", "generate_passphrase", "signing_timestamp",
           "Signer", "Verifier"]

EPOCH_2015_S = 1_420_070_400  # 2015-01-01 00:00:00 UTC
SIGNATURE_LEN = 13  # link id, timestamp (6), signature (6)
NEW_STREAM_WINDOW = 6_000_000  # a new stream may start at most 60 s (in 10 us) behind us
_SIGNED = mav.MAVLINK_IFLAG_SIGNED
_MARKER_V2 = mav.PROTOCOL_MARKER_V2
_CRC_TS = struct.Struct("<HBQ")  # CRC, link id, timestamp (of which 6 bytes are sent)


class Verdict(enum.Enum):
    """What the verifier says about one packet."""

    OK = "ok"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAYED = "replayed"


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte secret of a passphrase: SHA-256 of its ASCII bytes (MAVProxy's rule)."""
    try:
        raw = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise LinkConfigError("a signing passphrase must be ASCII") from None
    return hashlib.sha256(raw).digest()


def load_key_file(path: str | Path) -> bytes:
    """Read a key file: the passphrase is the first line, whitespace stripped.

    Raises
    ------
    LinkConfigError
        The file cannot be read, or its first line is empty, not ASCII or not one word.
    """
    try:
        text = Path(path).read_bytes().decode("ascii")
    except OSError as err:
        raise LinkConfigError(f"cannot read signing key file {path}: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise LinkConfigError(f"signing key file {path}: the passphrase must be ASCII") from None
    lines = text.splitlines()
    word = lines[0].strip() if lines else ""
    if not word:
        raise LinkConfigError(f"signing key file {path}: the first line (the passphrase) is empty")
    if len(word.split()) != 1:
        raise LinkConfigError(f"signing key file {path}: the passphrase must be one word "
                              "(MAVProxy's `signing key WORD` takes one)")
    return passphrase_key(word)


def generate_passphrase() -> str:
    """A random passphrase: 32 characters of [A-Za-z0-9_-] (192 bits)."""
    return secrets.token_urlsafe(24)


def write_key_file(path: str | Path, passphrase: str | None = None) -> str:
    """Write ``passphrase`` (a new random one by default) as a key file, mode 0600; return it."""
    passphrase = passphrase or generate_passphrase()
    p = Path(path)
    p.write_text(passphrase + "\n", encoding="ascii")
    p.chmod(0o600)
    return passphrase


def signing_timestamp(wall_s: float) -> int:
    """Wall time (s since the Unix epoch) in the signing's units: 10 us since 2015-01-01."""
    return max(0, int((wall_s - EPOCH_2015_S) * 100_000))


def _flag_crc_delta(payload_len: int) -> int:
    """How setting the SIGNED incompat flag changes the CRC of a packet with this payload
    length. The X.25 CRC is affine over GF(2): for two inputs of one length that differ in
    one bit, the CRCs differ by a constant that depends on the length only (not on the
    message id, its CRC_EXTRA or the payload), so signing needs no dialect lookup."""
    n = 10 + payload_len  # len .. msgid (9 bytes), payload, CRC_EXTRA
    zeros = bytes(n)
    flagged = bytearray(zeros)
    flagged[1] = _SIGNED  # incompat_flags is the second byte under the CRC
    return int(mav.x25crc(bytes(flagged)).crc ^ mav.x25crc(zeros).crc)


_CRC_DELTA = tuple(_flag_crc_delta(n) for n in range(256))


class Signer:
    """Signs outgoing MAVLink 2 packets with one secret.

    Parameters
    ----------
    key
        The 32-byte secret (:func:`passphrase_key`).
    link_id
        The link id written into each signature.
    clock
        Wall clock in s since the Unix epoch (``time.time``; tests give their own).
    """

    def __init__(self, key: bytes, link_id: int = 0, clock: Callable[[], float] = time.time) -> None:
        if len(key) != 32:
            raise LinkConfigError("a signing secret has 32 bytes")
        self._base = hashlib.sha256(key)
        self.link_id = link_id & 0xFF
        self._clock = clock
        self.last_timestamp = 0
        self.unsignable = 0  # bytes passed on unsigned (MAVLink 1, a packet cut short)

    def next_timestamp(self) -> int:
        """max(now, last used + 1): never twice the same, never backwards."""
        ts = max(signing_timestamp(self._clock()), self.last_timestamp + 1)
        self.last_timestamp = ts
        return ts

    @property
    def lead_s(self) -> float:
        """How far the last timestamp ran ahead of the wall clock (s; 0 when behind)."""
        return max(0.0, (self.last_timestamp - signing_timestamp(self._clock())) * 1e-5)

    def sign_packet(self, packet: bytes | bytearray) -> bytes:
        """One MAVLink 2 packet (signed or not) -> the same packet signed with our key."""
        length = packet[1]
        end = 10 + length
        crc = packet[end] | (packet[end + 1] << 8)
        flags = packet[2]
        if not flags & _SIGNED:
            crc ^= _CRC_DELTA[length]
        # next_timestamp() inlined: this runs for every packet of every control period
        ts = int((self._clock() - EPOCH_2015_S) * 100_000)
        if ts <= self.last_timestamp:
            ts = self.last_timestamp + 1
        self.last_timestamp = ts
        body = bytearray(packet[:end])
        body[2] = flags | _SIGNED
        body += _CRC_TS.pack(crc, self.link_id, ts)[:9]
        h = self._base.copy()
        h.update(body)
        body += h.digest()[:6]
        return bytes(body)

    def sign(self, data: bytes | bytearray) -> bytes:
        """Sign every MAVLink 2 packet of ``data`` (one or several concatenated)."""
        n = len(data)
        if n >= 12 and data[0] == mav.PROTOCOL_MARKER_V2:
            size = data[1] + 12 + (SIGNATURE_LEN if data[2] & _SIGNED else 0)
            if size == n:  # the usual case: one packet
                return self.sign_packet(data)
        out = bytearray()
        i = 0
        while i < n:
            if data[i] != mav.PROTOCOL_MARKER_V2 or i + 12 > n:
                self.unsignable += 1
                out += data[i:]
                break
            size = data[i + 1] + 12 + (SIGNATURE_LEN if data[i + 2] & _SIGNED else 0)
            if i + size > n:
                self.unsignable += 1
                out += data[i:]
                break
            out += self.sign_packet(data[i:i + size])
            i += size
        return bytes(out)


class Verifier:
    """Checks incoming packets against one secret, per (system, component, link id) stream.

    A stream's first packet is accepted if its timestamp is at most 60 s behind ours
    (the later of the wall clock and the newest timestamp accepted), as the MAVLink
    signing rules say; after that each packet must be newer than the stream's last.
    The signature is checked first: only authentic packets touch the stream table.
    """

    def __init__(self, key: bytes, clock: Callable[[], float] = time.time) -> None:
        if len(key) != 32:
            raise LinkConfigError("a signing secret has 32 bytes")
        self._base = hashlib.sha256(key)
        self._clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}
        self._newest = 0

    def check(self, packet: bytes | bytearray) -> Verdict:
        """The verdict on one whole MAVLink packet (its raw bytes)."""
        if packet[0] != _MARKER_V2 or not packet[2] & _SIGNED:
            return Verdict.UNSIGNED
        n = len(packet)
        if n < 12 + SIGNATURE_LEN:
            return Verdict.BAD_SIGNATURE
        h = self._base.copy()
        h.update(packet[:n - 6])
        if not hmac.compare_digest(h.digest()[:6], packet[n - 6:]):
            return Verdict.BAD_SIGNATURE
        ts = int.from_bytes(packet[n - 12:n - 6], "little")
        stream = (packet[5], packet[6], packet[n - 13])
        streams = self.streams
        last = streams.get(stream)
        if last is None:
            now = max(signing_timestamp(self._clock()), self._newest)
            if ts + NEW_STREAM_WINDOW < now:
                return Verdict.REPLAYED
        elif ts <= last:
            return Verdict.REPLAYED
        streams[stream] = ts
        if ts > self._newest:
            self._newest = ts
        return Verdict.OK
