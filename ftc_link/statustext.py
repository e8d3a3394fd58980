"""STATUSTEXT framing shared by every sender: the severity names and MAVLink 2 chunking.

A text longer than one message's 50 characters goes as chunks with one ``id`` and
``chunk_seq`` 0, 1, ...; the daemon's encoder and its GCS server both send them.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["SEVERITY", "STATUSTEXT_MAX_CHARS", "statustext_chunks"]

#: Severity names -> MAV_SEVERITY.
SEVERITY = {
    "emergency": mavlink.MAV_SEVERITY_EMERGENCY,
    "alert": mavlink.MAV_SEVERITY_ALERT,
    "critical": mavlink.MAV_SEVERITY_CRITICAL,
    "error": mavlink.MAV_SEVERITY_ERROR,
    "warning": mavlink.MAV_SEVERITY_WARNING,
    "notice": mavlink.MAV_SEVERITY_NOTICE,
    "info": mavlink.MAV_SEVERITY_INFO,
}
#: Characters one STATUSTEXT carries.
STATUSTEXT_MAX_CHARS = 50


def statustext_chunks(text: str, severity: int, text_id: int) -> list[mavlink.MAVLink_message]:
    """STATUSTEXT messages of ``text``: one if it fits in 50 characters, else MAVLink 2
    chunks with ``id = text_id`` (1..65535) and ``chunk_seq`` 0, 1, ...; a text of a whole
    number of chunks ends with an empty one, so the receiver knows it is complete."""
    data = text.encode("ascii", "replace")
    if len(data) <= STATUSTEXT_MAX_CHARS:
        return [mavlink.MAVLink_statustext_message(severity, data, 0, 0)]
    parts = [data[i:i + STATUSTEXT_MAX_CHARS] for i in range(0, len(data), STATUSTEXT_MAX_CHARS)]
    if len(parts[-1]) == STATUSTEXT_MAX_CHARS:
        parts.append(b"")
    return [mavlink.MAVLink_statustext_message(severity, p, text_id, k) for k, p in enumerate(parts[:256])]
