"""UDP sockets for the links: opening one for an endpoint, reading a datagram with its
kernel receive stamp and the kernel's drop count (Linux ancillary data).

Shared by :class:`ftc_link.transport.UdpTransport` (asyncio, the daemon and ``ftc
inject``) and the SITL's own loop.
"""

from __future__ import annotations

import socket
import struct
import sys
import time

from ftc_link.endpoint import Endpoint, Mode, resolve
from ftc_link.errors import LinkConfigError
from ftc_link.framing import LinkStats

__all__ = ["Address", "open_udp_socket", "recv_datagram", "RECV_BUFFER_BYTES"]

Address = tuple[str, int]
_LINUX = sys.platform.startswith("linux")
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if _LINUX else None)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if _LINUX else None)
_TIMESPEC = struct.Struct("@qq")
_U32 = struct.Struct("@I")
_ANC_BYTES = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_U32.size) if _LINUX else 0
RECV_BUFFER_BYTES = 1 << 20


def open_udp_socket(endpoint: Endpoint, *, blocking: bool = False) -> tuple[socket.socket, Address | None]:
    """A UDP socket for ``endpoint`` and the peer it is connected to (None for udpin).

    ``udpin`` binds HOST:PORT; ``udpout`` connects to HOST:PORT from an ephemeral port,
    so the kernel delivers datagrams from that address only. Kernel receive stamps and
    drop counting are switched on where the OS has them.

    Raises
    ------
    LinkConfigError
        The host does not resolve, or the address cannot be bound or connected.
    """
    if endpoint.mode is Mode.SERIAL:
        raise LinkConfigError(f"endpoint {endpoint} is not a UDP endpoint")
    addr = resolve(endpoint)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        if endpoint.mode is Mode.UDPIN:
            sock.bind(addr)
            remote = None
        else:
            sock.connect(addr)
            remote = addr
    except OSError as err:
        sock.close()
        raise LinkConfigError(f"cannot open {endpoint}: {err.strerror or err}") from None
    for option in (SO_TIMESTAMPNS, SO_RXQ_OVFL):
        if option is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, option, 1)
            except OSError:
                pass
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
    except OSError:
        pass
    sock.setblocking(blocking)
    return sock, remote


def recv_datagram(sock: socket.socket, stats: LinkStats) -> tuple[bytes, Address, int] | None:
    """Read one datagram: (data, sender, arrival as ``time.perf_counter_ns()``), or None.

    The arrival is the kernel's receive stamp where it has one (so it includes the time
    the datagram waited in the socket while this process did not run), else now. The
    kernel's count of datagrams dropped on this socket goes to ``stats.kernel_dropped``.
    None when nothing is waiting (or the socket's timeout passed); an ICMP error from a
    connected peer counts as ``stats.unsent``.
    """
    try:
        if _ANC_BYTES:
            data, ancdata, _flags, addr = sock.recvmsg(65535, _ANC_BYTES)
        else:
            data, addr = sock.recvfrom(65535)
            ancdata = []
    except (BlockingIOError, socket.timeout, InterruptedError):
        return None
    except ConnectionRefusedError:  # a connected peer's port is closed (ICMP)
        stats.unsent += 1
        return None
    except OSError:
        return None
    rx_ns = time.perf_counter_ns()
    for level, kind, payload in ancdata:
        if level != socket.SOL_SOCKET:
            continue
        if kind == SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(payload)
            waited_ns = time.time_ns() - (sec * 1_000_000_000 + nsec)
            if 0 <= waited_ns < 1_000_000_000:
                rx_ns -= waited_ns
        elif kind == SO_RXQ_OVFL and len(payload) >= _U32.size:
            # cumulative drops on the socket, stamped on the next datagram it queued
            stats.kernel_dropped = _U32.unpack_from(payload)[0]
    return data, addr, rx_ns
