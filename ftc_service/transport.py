"""The transport seam: an object with async ``recv``/``send`` and ``close``.

The daemon talks to the vehicle and to the ground station through this seam only, so
it runs unchanged over UDP (:class:`UdpTransport`) and over memory in tests
(:func:`memory_pair`). Both implementations parse what they receive with pymavlink's
parser (MAVLink 2, common dialect), one datagram at a time, and hand out decoded
message objects; the raw bytes of each stay available through ``msg.get_msgbuf()`` (the
flight log and the GCS link forward them without re-encoding).

Bad input is counted, never raised: a datagram that is not MAVLink, fails its CRC or
ends inside a message increments ``stats.malformed`` and its bytes are dropped.

Endpoint strings follow pymavlink's conventions:

``udpout:HOST:PORT``
    send to HOST:PORT from an ephemeral local port; receive the replies.
``udpin:HOST:PORT``
    listen on HOST:PORT; send to every peer heard from in the last ``peer_timeout_s``
    seconds of wall time.
"""

from __future__ import annotations

import asyncio
import collections
import socket
import struct
import sys
import time
from dataclasses import dataclass
from typing import Protocol

try:
    import fcntl
except ImportError:  # not on Windows: arrival is then the time a datagram is read
    fcntl = None  # type: ignore[assignment]

from pymavlink.dialects.v20 import common as mavlink

from ftc_service.errors import ConfigError, TransportClosed

Address = tuple[str, int]


@dataclass(slots=True)
class LinkStats:
    """Counters of one link (packets are MAVLink messages, datagrams are UDP payloads)."""

    received: int = 0  # good messages
    sent: int = 0  # packets handed to the OS (one per peer)
    malformed: int = 0
    unsent: int = 0  # sends dropped because no peer was known yet (udpin) or the OS refused


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed endpoint string: ``mode`` is ``udpin`` or ``udpout``."""

    mode: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_endpoint(text: str) -> Endpoint:
    """Parse ``udpin:HOST:PORT`` or ``udpout:HOST:PORT``.

    Raises
    ------
    ConfigError
        If the string has another form; the message shows the expected one.
    """
    parts = text.strip().split(":")
    if len(parts) != 3 or parts[0] not in ("udpin", "udpout"):
        raise ConfigError(
            f"endpoint {text!r} is not of the form udpin:HOST:PORT or udpout:HOST:PORT")
    mode, host, port_s = parts
    try:
        port = int(port_s)
    except ValueError:
        raise ConfigError(f"endpoint {text!r}: port {port_s!r} is not a number") from None
    if not 0 <= port <= 65535 or (mode == "udpout" and port == 0):
        raise ConfigError(f"endpoint {text!r}: port {port} is out of range")
    if not host:
        raise ConfigError(f"endpoint {text!r}: the host is empty")
    return Endpoint(mode, host, port)


class Transport(Protocol):
    """What the daemon needs from a link."""

    stats: LinkStats
    last_rx_ns: int  # time.perf_counter_ns() when the newest datagram arrived

    async def recv(self) -> mavlink.MAVLink_message:
        """The next decoded message; raises :class:`TransportClosed` once closed."""

    async def send(self, data: bytes) -> None:
        """Send one encoded MAVLink packet (or several concatenated)."""

    def send_nowait(self, data: bytes) -> None:
        """The same without awaiting (a datagram send never blocks)."""

    def close(self) -> None:
        """Stop receiving and release the socket; pending ``recv`` calls raise."""


class _Inbox:
    """Parse datagrams into messages and queue them for ``recv`` (shared by both transports)."""

    def __init__(self, stats: LinkStats) -> None:
        self.stats = stats
        self.last_rx_ns = 0
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._queue: collections.deque[mavlink.MAVLink_message] = collections.deque()
        self._waiter: asyncio.Future[None] | None = None
        self._closed = False

    def feed(self, data: bytes, rx_ns: int | None = None) -> None:
        """Parse one datagram; good messages are queued, everything else is counted.

        Each message gets ``_ftc_rx_ns``, the ``time.perf_counter_ns()`` of its arrival
        (``rx_ns``, default now; the daemon measures its loop latency from it).
        """
        self.last_rx_ns = now_ns = time.perf_counter_ns() if rx_ns is None else rx_ns
        parser = self._parser
        try:
            msgs = parser.parse_buffer(data)
        except Exception:  # pymavlink raises a few odd types on hostile input
            msgs = None
            self.stats.malformed += 1
        if parser.buf_len():  # a datagram ended inside a message: drop the fragment
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
            self.stats.malformed += 1
        if not msgs:
            return
        bad = mavlink.MAVLink_bad_data
        queued = 0
        for m in msgs:
            if isinstance(m, bad):
                self.stats.malformed += 1
            else:
                m._ftc_rx_ns = now_ns
                self._queue.append(m)
                queued += 1
        if queued:
            self.stats.received += queued
            waiter = self._waiter
            if waiter is not None and not waiter.done():
                waiter.set_result(None)

    async def recv(self) -> mavlink.MAVLink_message:
        queue = self._queue
        while not queue:
            if self._closed:
                raise TransportClosed("the link is closed")
            self._waiter = asyncio.get_running_loop().create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        return queue.popleft()

    def close(self) -> None:
        self._closed = True
        self._queue.clear()
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)


class _LinkBase:
    """What both transports share: stats, the parsing inbox, ``recv`` and async ``send``."""

    def __init__(self) -> None:
        self.stats = LinkStats()
        self._inbox = _Inbox(self.stats)

    @property
    def last_rx_ns(self) -> int:
        return self._inbox.last_rx_ns

    async def recv(self) -> mavlink.MAVLink_message:
        return await self._inbox.recv()

    async def send(self, data: bytes) -> None:
        self.send_nowait(data)

    def send_nowait(self, data: bytes) -> None:
        raise NotImplementedError


# Linux: the kernel's arrival time of the datagram last read from a socket (struct timespec)
SIOCGSTAMPNS = 0x8907 if sys.platform.startswith("linux") else None
_TIMESPEC = struct.Struct("@qq")
_NO_STAMP = bytes(_TIMESPEC.size)


def kernel_arrival_ns(sock: socket.socket | None) -> int | None:
    """How long ago (ns) the datagram just read from ``sock`` reached the host, or None.

    Read right after the datagram (SIOCGSTAMPNS); None where the OS gives no stamp or
    the wall clock stepped meanwhile.
    """
    if SIOCGSTAMPNS is None or fcntl is None or sock is None:
        return None
    try:
        sec, nsec = _TIMESPEC.unpack(fcntl.ioctl(sock.fileno(), SIOCGSTAMPNS, _NO_STAMP))
    except OSError:
        return None
    waited_ns = time.time_ns() - (sec * 1_000_000_000 + nsec)
    return waited_ns if 0 <= waited_ns < 1_000_000_000 else None


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: "UdpTransport") -> None:
        self._owner = owner
        self.sock: socket.socket | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.sock = transport.get_extra_info("socket")

    def datagram_received(self, data: bytes, addr: Address) -> None:
        rx_ns = time.perf_counter_ns()
        waited_ns = kernel_arrival_ns(self.sock)
        self._owner._on_datagram(data, addr, rx_ns - waited_ns if waited_ns is not None else rx_ns)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        self._owner.stats.unsent += 1


class UdpTransport(_LinkBase):
    """A MAVLink link over a UDP socket on the running asyncio loop.

    Create it with :meth:`open`. In ``udpout`` mode every send goes to the configured
    address; in ``udpin`` mode to each peer heard from recently.

    On Linux each datagram's arrival (``msg._ftc_rx_ns``) is the kernel's receive time
    (SIOCGSTAMPNS), so it also counts the time a datagram waited in the socket while
    this process was not running; elsewhere it is the time the datagram was read.
    """

    def __init__(self, endpoint: Endpoint, peer_timeout_s: float = 10.0) -> None:
        super().__init__()
        self.endpoint = endpoint
        self._peer_timeout_s = peer_timeout_s
        self._peers: dict[Address, float] = {}
        self._transport: asyncio.DatagramTransport | None = None
        self._remote: Address | None = None

    @classmethod
    async def open(cls, endpoint: Endpoint | str, peer_timeout_s: float = 10.0) -> "UdpTransport":
        """Bind the socket (``udpin``) or an ephemeral port (``udpout``) and start receiving."""
        if isinstance(endpoint, str):
            endpoint = parse_endpoint(endpoint)
        self = cls(endpoint, peer_timeout_s)
        loop = asyncio.get_running_loop()
        if endpoint.mode == "udpin":
            local: Address = (endpoint.host, endpoint.port)
        else:
            self._remote = (endpoint.host, endpoint.port)
            local = ("127.0.0.1" if endpoint.host in ("127.0.0.1", "localhost") else "0.0.0.0", 0)
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=local)
        except OSError as err:
            raise ConfigError(f"cannot open {endpoint}: {err.strerror or err}") from None
        self._transport = transport
        return self

    @property
    def local_address(self) -> Address:
        """The bound (host, port) of this link's socket."""
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")[:2]

    def _on_datagram(self, data: bytes, addr: Address, rx_ns: int) -> None:
        if self._remote is None:
            self._peers[addr] = time.monotonic()
        self._inbox.feed(data, rx_ns)

    def send_nowait(self, data: bytes) -> None:
        """Send without awaiting (UDP never blocks); the daemon's hot path uses this."""
        transport = self._transport
        if transport is None or transport.is_closing():
            self.stats.unsent += 1
            return
        if self._remote is not None:
            transport.sendto(data, self._remote)
            self.stats.sent += 1
            return
        if not self._peers:
            self.stats.unsent += 1
            return
        now = time.monotonic()
        for addr, seen in list(self._peers.items()):
            if now - seen > self._peer_timeout_s:
                del self._peers[addr]
                continue
            transport.sendto(data, addr)
            self.stats.sent += 1

    def close(self) -> None:
        self._inbox.close()
        if self._transport is not None:
            self._transport.close()


class MemoryTransport(_LinkBase):
    """One end of an in-memory link (see :func:`memory_pair`).

    ``send`` delivers the bytes to the other end, which parses them exactly as a UDP
    datagram; :meth:`feed` delivers raw bytes to this end as if a datagram arrived.
    """

    def __init__(self) -> None:
        super().__init__()
        self.peer: MemoryTransport | None = None
        self.sent_packets: list[bytes] = []

    def feed(self, data: bytes) -> None:
        self._inbox.feed(data)

    def send_nowait(self, data: bytes) -> None:
        self.sent_packets.append(bytes(data))
        self.stats.sent += 1
        if self.peer is not None and not self.peer._inbox._closed:
            self.peer.feed(bytes(data))

    def recv_nowait(self) -> mavlink.MAVLink_message | None:
        """The next queued message, or None (for tests that poll)."""
        queue = self._inbox._queue
        return queue.popleft() if queue else None

    def close(self) -> None:
        self._inbox.close()


def memory_pair() -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory link ends: what one sends, the other receives."""
    a, b = MemoryTransport(), MemoryTransport()
    a.peer, b.peer = b, a
    return a, b
