"""Exceptions of the ftc_service package: one small tree, messages say what to do."""

from __future__ import annotations

from ftc_link.errors import LinkClosed

__all__ = ["ConfigError", "FtcServiceError", "GuidanceError", "TransportClosed"]


class FtcServiceError(Exception):
    """Base class of the service's errors."""


class ConfigError(FtcServiceError):
    """Invalid daemon configuration or command-line value (exit code 2)."""


# ``recv`` on a closed link raises the link layer's LinkClosed; the old name stays
TransportClosed = LinkClosed


class GuidanceError(FtcServiceError):
    """A guidance command (take-off, goto, velocity, hold, land) the controller cannot follow now."""
