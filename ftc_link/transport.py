"""The transport seam: an object with async ``recv``/``send`` and ``close``.

The daemon and ``ftc inject`` talk to their peers through this seam only, so they run
unchanged over UDP (:class:`UdpTransport`), a serial line (:class:`SerialTransport`)
and memory in tests (:func:`memory_pair`). Every implementation parses what it receives
with one :class:`~ftc_link.framing.FrameParser` (MAVLink 2, common dialect, signatures
verified when the link has a key) and hands out decoded messages; the raw bytes of each
stay available through ``msg.get_msgbuf()``. With a key, every packet sent is signed
here (``send``), so no caller signs by itself.

Each message also carries ``msg._ftc_src``, the address it came from (UDP: the sender's
(host, port); memory: the sending end's ``address``; serial: None), so a consumer can
hold to the peer it locked onto.

A link that must not take more than a bounded share of the event loop (the daemon's GCS
link) gets an :class:`RxLimit` (:meth:`~_LinkBase.limit_input`): UDP reads stop for
the rest of a window once its datagram or byte budget is spent (the kernel's socket
buffer holds the rest and drops, counted, what it cannot), each source address has a
datagram rate of its own (excess dropped unparsed: ``stats.source_limited``), and the
queue of parsed messages is bounded (excess dropped: ``stats.queue_dropped``).

Bad input is counted in ``stats`` (:class:`~ftc_link.framing.LinkStats`), never raised.
"""

from __future__ import annotations

import asyncio
import collections
import socket
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from pymavlink.dialects.v20 import common as mavlink

from ftc_link.endpoint import Endpoint, Mode, parse_endpoint
from ftc_link.errors import LinkClosed, LinkConfigError
from ftc_link.framing import FrameParser, LinkStats
from ftc_link.signing import Signer, Verifier
from ftc_link.udp import Address, open_udp_socket, recv_datagram

if TYPE_CHECKING:  # pyserial is imported only when a serial link opens
    import serial

__all__ = ["Transport", "LinkStats", "RxLimit", "SourceLimiter", "UdpTransport", "SerialTransport",
           "MemoryTransport", "memory_pair", "open_transport"]

_BATCH = 64  # datagrams read per wake-up before the loop runs other work
_MAX_SOURCES = 1024  # source buckets kept; more (spoofed addresses) start the table afresh


@dataclass(frozen=True, slots=True)
class RxLimit:
    """How much of the event loop one link's input may take.

    ``window_s``: the budget's window (the daemon uses its control period). Per window at
    most ``datagrams_per_window`` datagrams are read from the socket and at most
    ``bytes_per_window`` bytes parsed (a bigger datagram is parsed and the debt paid by the
    next windows); then reading pauses to the window's end. Each source address may have
    ``source_hz`` datagrams a second parsed (a burst of ``source_burst``); at most
    ``queue_max`` parsed messages wait for the consumer. A UDP socket's receive buffer is
    cut to ``socket_buffer_bytes`` (the kernel doubles it), so what waits there while
    reading pauses is bounded too (the kernel's drops: ``stats.kernel_dropped``).
    """

    window_s: float = 0.005
    datagrams_per_window: int = 32
    bytes_per_window: int = 512
    source_hz: float = 200.0
    source_burst: int = 50
    queue_max: int = 64
    socket_buffer_bytes: int = 65536


class SourceLimiter:
    """Token buckets per source address (``source_hz``, burst ``source_burst``)."""

    def __init__(self, limit: RxLimit) -> None:
        self.hz = limit.source_hz
        self.burst = float(limit.source_burst)
        self._buckets: dict[object, list[float]] = {}  # source -> [tokens, monotonic s]

    def admit(self, source: object, now_s: float) -> bool:
        """True if one more datagram of ``source`` may be parsed at ``now_s``."""
        bucket = self._buckets.get(source)
        if bucket is None:
            if len(self._buckets) >= _MAX_SOURCES:
                self._buckets.clear()
            self._buckets[source] = bucket = [self.burst, now_s]
        tokens = min(self.burst, bucket[0] + (now_s - bucket[1]) * self.hz)
        bucket[1] = now_s
        if tokens < 1.0:
            bucket[0] = tokens
            return False
        bucket[0] = tokens - 1.0
        return True


class Transport(Protocol):
    """What the daemon needs from a link."""

    stats: LinkStats

    @property
    def last_rx_ns(self) -> int:
        """``time.perf_counter_ns()`` when the newest datagram arrived."""

    async def recv(self) -> mavlink.MAVLink_message:
        """The next accepted message; raises :class:`LinkClosed` once closed."""

    async def send(self, data: bytes | bytearray) -> None:
        """Send one encoded MAVLink packet (or several concatenated)."""

    def send_nowait(self, data: bytes | bytearray) -> None:
        """The same without awaiting (a datagram send never blocks)."""

    def close(self) -> None:
        """Stop receiving and release the socket; pending ``recv`` calls raise."""

    def limit_input(self, limit: RxLimit) -> None:
        """Bound what receiving may cost from now on (:class:`RxLimit`)."""


class _Inbox:
    """Parse received bytes into messages and queue them for ``recv``."""

    def __init__(self, stats: LinkStats, verifier: Verifier | None, stream: bool = False) -> None:
        self.stats = stats
        self.last_rx_ns = 0
        self.parser = FrameParser(stats, verifier, stream=stream)
        self._queue: collections.deque[mavlink.MAVLink_message] = collections.deque()
        self._waiter: asyncio.Future[None] | None = None
        self._closed = False
        self.queue_max: int | None = None  # RxLimit.queue_max, None: unbounded

    def feed(self, data: bytes, rx_ns: int | None = None, src: object = None) -> int:
        """Parse bytes from ``src``; accepted messages are queued; returns how many."""
        self.last_rx_ns = now_ns = time.perf_counter_ns() if rx_ns is None else rx_ns
        msgs = self.parser.parse(data, now_ns)
        if msgs:
            for m in msgs:
                m._ftc_src = src
            room = None if self.queue_max is None else self.queue_max - len(self._queue)
            if room is not None and room < len(msgs):
                self.stats.queue_dropped += len(msgs) - max(0, room)
                msgs = msgs[:max(0, room)]
            self._queue.extend(msgs)
            waiter = self._waiter
            if waiter is not None and not waiter.done():
                waiter.set_result(None)
        return len(msgs)

    async def recv(self) -> mavlink.MAVLink_message:
        queue = self._queue
        while not queue:
            if self._closed:
                raise LinkClosed("the link is closed")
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
    """What every transport shares: stats, the inbox, signing, ``recv`` and async ``send``."""

    def __init__(self, signing_key: bytes | None = None, *, stream: bool = False) -> None:
        self.stats = LinkStats()
        self.signer = Signer(signing_key) if signing_key is not None else None
        self._inbox = _Inbox(self.stats, Verifier(signing_key) if signing_key is not None else None, stream)

    @property
    def signed(self) -> bool:
        return self.signer is not None

    @property
    def last_rx_ns(self) -> int:
        return self._inbox.last_rx_ns

    async def recv(self) -> mavlink.MAVLink_message:
        return await self._inbox.recv()

    def recv_nowait(self) -> mavlink.MAVLink_message | None:
        """The next queued message, or None (for pollers and tests)."""
        queue = self._inbox._queue
        return queue.popleft() if queue else None

    async def send(self, data: bytes | bytearray) -> None:
        self.send_nowait(data)

    def _outgoing(self, data: bytes | bytearray) -> bytes | bytearray:
        signer = self.signer
        return signer.sign(data) if signer is not None else data

    def send_nowait(self, data: bytes | bytearray) -> None:
        raise NotImplementedError

    def limit_input(self, limit: RxLimit) -> None:
        """Bound the queue of parsed messages (every transport); UDP also budgets reads."""
        self._inbox.queue_max = limit.queue_max


class UdpTransport(_LinkBase):
    """A MAVLink link over a UDP socket on the running asyncio loop.

    Create it with :meth:`open`. ``udpout``: the socket is connected to the configured
    address and takes datagrams from it only. ``udpin``: sends go to each peer that sent
    an accepted message within ``peer_timeout_s``.

    The socket is read with ``recvmsg`` from ``loop.add_reader`` (asyncio's datagram
    endpoint gives no ancillary data), so each message's arrival (``msg._ftc_rx_ns``)
    is the kernel's receive stamp and ``stats.kernel_dropped`` the kernel's drop count
    on Linux.
    """

    def __init__(self, endpoint: Endpoint, peer_timeout_s: float = 10.0,
                 signing_key: bytes | None = None) -> None:
        super().__init__(signing_key)
        self.endpoint = endpoint
        self._peer_timeout_s = peer_timeout_s
        self._peers: dict[Address, float] = {}
        self._sock: socket.socket | None = None
        self._remote: Address | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._limit: RxLimit | None = None
        self._sources: SourceLimiter | None = None
        self._datagram_tokens = self._byte_tokens = self._refilled_s = 0.0
        self._paused: asyncio.TimerHandle | None = None

    @classmethod
    async def open(cls, endpoint: Endpoint | str, peer_timeout_s: float = 10.0,
                   signing_key: bytes | None = None) -> "UdpTransport":
        """Bind (``udpin``) or connect (``udpout``) the socket and start receiving.

        Raises
        ------
        LinkConfigError
            A bad endpoint string, a host that does not resolve, an address in use.
        """
        if isinstance(endpoint, str):
            endpoint = parse_endpoint(endpoint)
        self = cls(endpoint, peer_timeout_s, signing_key)
        self._sock, self._remote = open_udp_socket(endpoint)
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self._sock.fileno(), self._readable)
        return self

    @property
    def local_address(self) -> Address:
        """The bound (host, port) of this link's socket."""
        assert self._sock is not None
        host, port = self._sock.getsockname()[:2]  # AF_INET: (host, port)
        return str(host), int(port)

    @property
    def remote(self) -> Address | None:
        """The peer a ``udpout`` socket is connected to (None for ``udpin``)."""
        return self._remote

    def limit_input(self, limit: RxLimit) -> None:
        """Read at most the limit's datagrams and bytes per window, each source at its rate
        (module docstring); the queue of parsed messages is bounded."""
        super().limit_input(limit)
        self._limit = limit
        self._sources = SourceLimiter(limit)
        self._datagram_tokens = float(limit.datagrams_per_window)
        self._byte_tokens = float(limit.bytes_per_window)
        self._refilled_s = time.monotonic()
        if self._sock is not None:
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, limit.socket_buffer_bytes)
            except OSError:
                pass

    def _readable(self) -> None:
        sock, stats, inbox = self._sock, self.stats, self._inbox
        if sock is None:
            return
        if self._limit is not None:
            self._read_limited(sock)
            return
        for _ in range(_BATCH):
            got = recv_datagram(sock, stats)
            if got is None:
                return
            data, addr, rx_ns = got
            if inbox.feed(data, rx_ns, addr) and self._remote is None:
                self._peers[addr] = time.monotonic()

    def _read_limited(self, sock: socket.socket) -> None:
        """Read within the budget of :class:`RxLimit`; once it is spent, pause reading."""
        limit, sources, stats, inbox = self._limit, self._sources, self.stats, self._inbox
        assert limit is not None and sources is not None
        now_s = time.monotonic()
        windows = (now_s - self._refilled_s) / limit.window_s
        self._refilled_s = now_s
        self._datagram_tokens = min(float(limit.datagrams_per_window),
                                    self._datagram_tokens + windows * limit.datagrams_per_window)
        self._byte_tokens = min(float(limit.bytes_per_window), self._byte_tokens + windows * limit.bytes_per_window)
        while self._datagram_tokens >= 1.0 and self._byte_tokens > 0.0:
            got = recv_datagram(sock, stats)
            if got is None:
                return
            data, addr, rx_ns = got
            self._datagram_tokens -= 1.0
            if not sources.admit(addr, now_s):
                stats.source_limited += 1
                continue
            self._byte_tokens -= len(data)
            if inbox.feed(data, rx_ns, addr) and self._remote is None:
                self._peers[addr] = now_s
        # spent: the socket's buffer holds the rest until a window's budget (and any byte debt) is back
        windows = 1.0 if self._byte_tokens > 0.0 else 1.0 - self._byte_tokens / limit.bytes_per_window
        loop = self._loop
        assert loop is not None
        loop.remove_reader(sock.fileno())
        self._paused = loop.call_later(windows * limit.window_s, self._resume)

    def _resume(self) -> None:
        self._paused = None
        if self._sock is not None and self._loop is not None:
            self._loop.add_reader(self._sock.fileno(), self._readable)

    def send_nowait(self, data: bytes | bytearray) -> None:
        """Send without awaiting (UDP never blocks); the daemon's hot path uses this."""
        sock = self._sock
        if sock is None:
            self.stats.unsent += 1
            return
        data = self._outgoing(data)
        if self._remote is not None:
            try:
                sock.send(data)
                self.stats.sent += 1
            except OSError:
                self.stats.unsent += 1
            return
        if not self._peers:
            self.stats.unsent += 1
            return
        now = time.monotonic()
        for addr, seen in list(self._peers.items()):
            if now - seen > self._peer_timeout_s:
                del self._peers[addr]
                continue
            try:
                sock.sendto(data, addr)
                self.stats.sent += 1
            except OSError:
                self.stats.unsent += 1

    def close(self) -> None:
        self._inbox.close()
        if self._paused is not None:
            self._paused.cancel()
            self._paused = None
        sock, self._sock = self._sock, None
        if sock is not None:
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(sock.fileno())
            sock.close()


class SerialTransport(_LinkBase):
    """A MAVLink link over a serial line (pyserial): ``serial:DEVICE:BAUD``.

    The line is a byte stream: a frame split across reads is joined, not dropped.
    Writes never block (``write_timeout=0``); what the line cannot take is ``unsent``.
    """

    def __init__(self, port: serial.SerialBase, signing_key: bytes | None = None) -> None:
        super().__init__(signing_key, stream=True)
        self._port: serial.SerialBase | None = port
        self._loop: asyncio.AbstractEventLoop | None = None
        self._fd: int | None = None

    @classmethod
    async def open(cls, endpoint: Endpoint | str, signing_key: bytes | None = None) -> "SerialTransport":
        """Open the device and start reading.

        Raises
        ------
        LinkConfigError
            Not a serial endpoint, or the device cannot be opened.
        """
        import serial  # pyserial: only a serial link needs it

        if isinstance(endpoint, str):
            endpoint = parse_endpoint(endpoint)
        if endpoint.mode is not Mode.SERIAL:
            raise LinkConfigError(f"endpoint {endpoint} is not a serial endpoint")
        try:
            port = serial.serial_for_url(endpoint.device, baudrate=endpoint.baud, timeout=0,
                                         write_timeout=0)
        except (serial.SerialException, ValueError, OSError) as err:
            raise LinkConfigError(f"cannot open {endpoint}: {err}") from None
        self = cls(port, signing_key)
        self._loop = asyncio.get_running_loop()
        try:
            self._fd = port.fileno()
        except Exception:  # a URL handler without a file descriptor (loop://): poll
            self._fd = None
        if self._fd is not None:
            self._loop.add_reader(self._fd, self._readable)
        else:
            self._loop.call_soon(self._poll)
        return self

    def _readable(self) -> None:
        port = self._port
        if port is None:
            return
        try:
            # every pyserial back end has in_waiting; the stubs' SerialBase lacks it
            data = port.read(port.in_waiting or 1)  # type: ignore[attr-defined]
        except Exception:  # the device went away: nothing more to read
            data = b""
        if data:
            self._inbox.feed(data)

    def _poll(self) -> None:
        if self._port is None:
            return
        self._readable()
        assert self._loop is not None
        self._loop.call_later(0.001, self._poll)

    def send_nowait(self, data: bytes | bytearray) -> None:
        port = self._port
        if port is None:
            self.stats.unsent += 1
            return
        try:
            port.write(self._outgoing(data))
            self.stats.sent += 1
        except Exception:  # serial.SerialTimeoutException (line full), a device that went away
            self.stats.unsent += 1

    def close(self) -> None:
        self._inbox.close()
        port, self._port = self._port, None
        if port is not None:
            if self._fd is not None and self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(self._fd)
            port.close()


class MemoryTransport(_LinkBase):
    """One end of an in-memory link (see :func:`memory_pair`).

    ``send`` delivers the bytes (signed if this end has a key) to the other end, which
    parses them exactly as a UDP datagram; :meth:`feed` delivers raw bytes to this end
    as if a datagram arrived.
    """

    def __init__(self, signing_key: bytes | None = None, address: Address = ("memory", 0)) -> None:
        super().__init__(signing_key)
        self.peer: MemoryTransport | None = None
        self.address = address  # the source address the peer's messages carry (``_ftc_src``)
        self.sent_packets: list[bytes] = []
        self._sources: SourceLimiter | None = None

    def limit_input(self, limit: RxLimit) -> None:
        """The queue bound and the per-source rate (memory is never read late: no read budget)."""
        super().limit_input(limit)
        self._sources = SourceLimiter(limit)

    def feed(self, data: bytes, src: Address | None = None) -> None:
        """Deliver ``data`` as a datagram from ``src`` (default: the peer's address)."""
        if src is None:
            src = self.peer.address if self.peer is not None else None
        sources = self._sources
        if sources is not None and not sources.admit(src, time.monotonic()):
            self.stats.source_limited += 1
            return
        self._inbox.feed(data, None, src)

    def send_nowait(self, data: bytes | bytearray) -> None:
        data = bytes(self._outgoing(data))  # kept: a bytes copy of what went out
        self.sent_packets.append(data)
        self.stats.sent += 1
        if self.peer is not None and not self.peer._inbox._closed:
            self.peer.feed(data, self.address)

    def close(self) -> None:
        self._inbox.close()


def memory_pair(signing_key: bytes | None = None) -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory link ends: what one sends, the other receives."""
    a, b = MemoryTransport(signing_key, ("memory", 1)), MemoryTransport(signing_key, ("memory", 2))
    a.peer, b.peer = b, a
    return a, b


async def open_transport(endpoint: Endpoint | str, *, signing_key: bytes | None = None,
                         peer_timeout_s: float = 10.0) -> UdpTransport | SerialTransport:
    """The transport an endpoint string names (UDP or serial), opened.

    Raises
    ------
    LinkConfigError
        The endpoint is invalid or cannot be opened (the message says why).
    """
    if isinstance(endpoint, str):
        endpoint = parse_endpoint(endpoint)
    if endpoint.mode is Mode.SERIAL:
        return await SerialTransport.open(endpoint, signing_key)
    return await UdpTransport.open(endpoint, peer_timeout_s, signing_key)
