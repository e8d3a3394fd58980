"""Endpoint strings: where a link goes.

``udpin:HOST:PORT``
    listen on HOST:PORT (port 0: any free port); send to every peer heard from recently.
``udpout:HOST:PORT``
    send to HOST:PORT from an ephemeral local port; the socket is connected, so it
    takes datagrams from that address only.
``serial:DEVICE:BAUD``
    a serial line (a companion computer's UART, a telemetry radio), e.g.
    ``serial:/dev/ttyAMA0:921600``.

Parsing only checks the form; :func:`resolve` looks the host up (a name that does not
resolve is a :class:`LinkConfigError` with a message, not a socket exception).
"""

from __future__ import annotations

import enum
import socket
from dataclasses import dataclass

from ftc_link.errors import LinkConfigError

__all__ = ["Mode", "Endpoint", "parse_endpoint", "resolve"]

_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE:BAUD"


class Mode(str, enum.Enum):
    UDPIN = "udpin"
    UDPOUT = "udpout"
    SERIAL = "serial"


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed endpoint: ``host``/``port`` for UDP, ``host`` = device and ``port`` =
    baud rate for serial."""

    mode: Mode
    host: str
    port: int

    @property
    def device(self) -> str:
        return self.host

    @property
    def baud(self) -> int:
        return self.port

    @property
    def is_udp(self) -> bool:
        return self.mode is not Mode.SERIAL

    def __str__(self) -> str:
        return f"{self.mode.value}:{self.host}:{self.port}"


def parse_endpoint(text: str) -> Endpoint:
    """Parse an endpoint string (see the module docstring).

    Raises
    ------
    LinkConfigError
        If the string has another form; the message shows the expected ones.
    """
    if not isinstance(text, str):
        raise LinkConfigError(f"endpoint {text!r} is not a string of the form {_FORMS}")
    mode_s, sep, rest = text.strip().partition(":")
    try:
        mode = Mode(mode_s)
    except ValueError:
        raise LinkConfigError(f"endpoint {text!r} is not of the form {_FORMS}") from None
    host, sep2, number = rest.rpartition(":")
    if not sep or not sep2 or (mode is not Mode.SERIAL and ":" in host):
        raise LinkConfigError(f"endpoint {text!r} is not of the form {_FORMS}")
    what = "baud rate" if mode is Mode.SERIAL else "port"
    if not (number.isascii() and number.isdigit()):
        raise LinkConfigError(f"endpoint {text!r}: {what} {number!r} is not a number")
    value = int(number)
    if mode is Mode.SERIAL:
        if not host:
            raise LinkConfigError(f"endpoint {text!r}: the device is empty")
        if not 50 <= value <= 20_000_000:
            raise LinkConfigError(f"endpoint {text!r}: baud rate {value} is out of range")
        return Endpoint(mode, host, value)
    if not 0 <= value <= 65535 or (mode is Mode.UDPOUT and value == 0):
        raise LinkConfigError(f"endpoint {text!r}: port {value} is out of range")
    if not host:
        raise LinkConfigError(f"endpoint {text!r}: the host is empty")
    return Endpoint(mode, host, value)


def resolve(endpoint: Endpoint) -> tuple[str, int]:
    """The IPv4 (address, port) of a UDP endpoint.

    Raises
    ------
    LinkConfigError
        If the host does not resolve to an IPv4 address.
    """
    try:
        infos = socket.getaddrinfo(endpoint.host, endpoint.port, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError, OSError) as err:
        reason = getattr(err, "strerror", None) or str(err)
        raise LinkConfigError(f"endpoint {endpoint}: host {endpoint.host!r} does not resolve "
                              f"({reason})") from None
    if not infos:
        raise LinkConfigError(f"endpoint {endpoint}: host {endpoint.host!r} has no IPv4 address")
    return str(infos[0][4][0]), endpoint.port
