"""Exceptions of the ``mixers`` package.

One small tree, so a caller can catch everything the package raises with
:class:`MixersError` and a CLI can turn it into a message and exit code 2.
"""

from __future__ import annotations

__all__ = ["AirframeError", "AllocationError", "FaultSetError", "MixersError", "TableError"]


class MixersError(Exception):
    """Base class of every error raised by :mod:`mixers`."""


class AirframeError(MixersError, ValueError):
    """An airframe file or name is invalid; the message names the field and the problem."""


class FaultSetError(MixersError, ValueError):
    """A set of failed motors is invalid (unknown motor number, repeated, malformed)."""


class TableError(MixersError):
    """An offline mixer table cannot be built, read or used (wrong airframe, bad file)."""


class AllocationError(MixersError):
    """A runtime allocation cannot be made (for example no law for this fault set)."""
