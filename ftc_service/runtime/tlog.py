"""``flight.tlog``: every MAVLink packet the service saw or sent, as QGroundControl and
MAVProxy write it: an 8-byte big-endian timestamp (microseconds since the Unix epoch)
followed by the raw packet. pymavlink's ``mavutil.mavlink_connection(path)`` and
``mavlogdump.py`` read it.

Packets are appended to a buffer and written with one unbuffered ``write`` per
:meth:`TlogWriter.flush`; the daemon flushes once per control period (and after its
reports), so a killed process loses at most the packets of the current period.
"""

from __future__ import annotations

__all__ = ["TlogWriter"]

import os
import struct
from pathlib import Path

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append-only tlog file.

    Parameters
    ----------
    path:
        The file; its directory is created, an existing file is appended to.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._buf = bytearray()
        self.packets = 0

    def add(self, time_usec: int, packet: bytes | bytearray) -> None:
        """Queue one packet stamped ``time_usec``; written at the next :meth:`flush`."""
        self._buf += _STAMP.pack(time_usec)
        self._buf += packet
        self.packets += 1

    def flush(self) -> None:
        """Write the queued packets to the file (one system call)."""
        if self._buf and self._fd is not None:
            view = memoryview(self._buf)
            while view:
                view = view[os.write(self._fd, view):]
            view.release()
            self._buf.clear()

    def discard(self) -> None:
        """Drop the queued packets (after a failed :meth:`flush`, so they are not retried)."""
        self._buf.clear()

    def close(self) -> None:
        """Flush and close (the file is closed even if the flush fails); later calls do nothing."""
        if self._fd is not None:
            try:
                self.flush()
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
