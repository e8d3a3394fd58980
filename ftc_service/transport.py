"""The daemon's transport seam, now in the shared link layer :mod:`ftc_link`.

Re-exported here so code written against ``ftc_service.transport`` keeps working; new
code imports :mod:`ftc_link.transport` and :mod:`ftc_link.endpoint` directly.
"""

from __future__ import annotations

from ftc_link.endpoint import Endpoint, Mode, parse_endpoint
from ftc_link.framing import LinkStats
from ftc_link.transport import (MemoryTransport, SerialTransport, Transport, UdpTransport, memory_pair,
                                open_transport)

__all__ = ["Endpoint", "Mode", "parse_endpoint", "LinkStats", "Transport", "UdpTransport",
           "SerialTransport", "MemoryTransport", "memory_pair", "open_transport"]
