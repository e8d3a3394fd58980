"""The SITL's own parameters, served by the MAVLink parameter protocol: the table is the
link layer's (:mod:`ftc_link.params`), re-exported here."""

from __future__ import annotations

from ftc_link.params import Param, ParamTable

__all__ = ["Param", "ParamTable"]
