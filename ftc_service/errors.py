"""Exceptions of the ftc_service package: one small tree, messages say what to do."""

from __future__ import annotations


class FtcServiceError(Exception):
    """Base class of the service's errors."""


class ConfigError(FtcServiceError):
    """Invalid daemon configuration or command-line value (exit code 2)."""


class TransportClosed(FtcServiceError):
    """Raised by ``recv`` on a link that has been closed."""
