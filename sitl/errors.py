"""Exceptions of the SITL package."""

from __future__ import annotations

__all__ = ["EndpointError", "PlantError", "ScenarioError", "SitlError"]


class SitlError(Exception):
    """Base class of every error raised by :mod:`sitl`."""


class ScenarioError(SitlError):
    """A scenario file is missing, not TOML, or has an invalid or unknown key."""


class PlantError(SitlError):
    """The plant was asked for something impossible (bad motor number, fault kind, step)."""


class EndpointError(SitlError):
    """The MAVLink endpoint cannot start (bad address, port in use)."""
