"""Exceptions of the link layer: one small tree, messages say what to do."""

from __future__ import annotations

__all__ = ["LinkError", "LinkConfigError", "LinkClosed"]


class LinkError(Exception):
    """Base class of the link layer's errors."""


class LinkConfigError(LinkError, ValueError):
    """An endpoint string, a host, a device or a signing key file that cannot be used."""


class LinkClosed(LinkError):
    """Raised by ``recv`` on a link that has been closed."""
