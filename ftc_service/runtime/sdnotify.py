"""The systemd notify protocol (``sd_notify``), in a few lines and without python-systemd.

Under ``Type=notify`` systemd passes ``NOTIFY_SOCKET`` (a unix datagram socket: a path,
or ``@name`` for the abstract namespace) and, with ``WatchdogSec=``, ``WATCHDOG_USEC``
(and ``WATCHDOG_PID``). The daemon sends one datagram per state change:

- ``READY=1`` once it is ready to command the vehicle (core built, links open);
- ``WATCHDOG=1`` from its control loop, at most every quarter of ``WATCHDOG_USEC``, so
  that a loop that hangs stops the pings and systemd restarts the daemon;
- ``STOPPING=1`` when it shuts down.

Without ``NOTIFY_SOCKET`` every call is a no-op; without ``WATCHDOG_USEC`` (or with a
``WATCHDOG_PID`` of another process) :meth:`SdNotifier.watchdog` is. A send that fails
is counted in :attr:`SdNotifier.errors`, never raised: the notify socket must not be
able to stop the control loop. The socket is created at start, so a ping in flight is
one non-blocking ``sendto``.
"""

from __future__ import annotations

import math
import os
import socket
from collections.abc import Mapping

__all__ = ["SdNotifier"]


def _address(raw: str) -> str | bytes:
    """``@name`` is the abstract namespace (a leading NUL byte), anything else a path."""
    if raw.startswith("@"):
        return b"\0" + raw[1:].encode()
    return raw


class SdNotifier:
    """Sender of sd_notify datagrams (see the module docstring).

    Parameters
    ----------
    address
        The ``NOTIFY_SOCKET`` value, or ``None`` (no-op).
    watchdog_s
        The watchdog timeout (``WATCHDOG_USEC`` in seconds), or ``None`` for no pings.
    """

    def __init__(self, address: str | None, watchdog_s: float | None = None) -> None:
        self.address = address
        self.watchdog_s = watchdog_s
        self.sent: dict[str, int] = {}
        self.errors = 0
        self._sock: socket.socket | None = None
        self._target: str | bytes | None = None
        if address:
            self._target = _address(address)
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self._sock.setblocking(False)
            except OSError:  # no unix sockets here: run without notifications
                self.errors += 1
                self._sock = None
        pings = self._sock is not None and watchdog_s is not None and watchdog_s > 0
        self._ping_interval_s = watchdog_s / 4.0 if pings and watchdog_s is not None else math.inf
        self._next_ping_s = -math.inf if pings else math.inf

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> "SdNotifier":
        """The notifier systemd's environment describes (``NOTIFY_SOCKET``, ``WATCHDOG_USEC``,
        ``WATCHDOG_PID``); a no-op one outside systemd."""
        env = os.environ if environ is None else environ
        watchdog_s = None
        try:
            usec = int(env.get("WATCHDOG_USEC", ""))
            pid = env.get("WATCHDOG_PID")
            if usec > 0 and (pid is None or int(pid) == os.getpid()):
                watchdog_s = usec / 1e6
        except ValueError:
            pass
        return cls(env.get("NOTIFY_SOCKET") or None, watchdog_s)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    @property
    def watchdog_enabled(self) -> bool:
        return self._ping_interval_s != math.inf

    def notify(self, state: str) -> bool:
        """Send one state string (e.g. ``"READY=1\\nSTATUS=flying"``); False if not sent."""
        if self._sock is None or self._target is None:
            return False
        try:
            self._sock.sendto(state.encode(), self._target)
        except OSError:
            self.errors += 1
            return False
        key = state.split("=", 1)[0]
        self.sent[key] = self.sent.get(key, 0) + 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (and a ``STATUS=`` line)."""
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1`` (and a ``STATUS=`` line)."""
        return self.notify("STOPPING=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self, now_s: float) -> None:
        """``WATCHDOG=1`` if a quarter of the watchdog timeout has passed since the last
        ping (``now_s``: a monotonic wall time). Cheap when disabled: one comparison."""
        if now_s < self._next_ping_s:
            return
        self._next_ping_s = now_s + self._ping_interval_s
        self.notify("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
            self._next_ping_s = math.inf
