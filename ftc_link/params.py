"""A table of MAVLink parameters, served by the parameter protocol (the SITL's and the
daemon's own).

A parameter is a name (at most 16 characters, MAVLink's limit), a getter, an optional
setter (read-only parameters, counters and the seed, have none), its MAVLink type
(MAV_PARAM_TYPE_REAL32 unless given; the value always travels as a float) and, for a
settable one, its range ``[low, high]`` (``None``: unbounded on that side): a value
outside it is refused by whoever serves the table (the daemon's
:func:`ftc_service.gcs.params.set_checked`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

__all__ = ["Param", "ParamTable", "PARAM_TYPE_REAL32", "PARAM_TYPE_INT32"]

PARAM_TYPE_REAL32 = 9  # MAV_PARAM_TYPE_REAL32
PARAM_TYPE_INT32 = 6   # MAV_PARAM_TYPE_INT32


@dataclass(frozen=True, slots=True)
class Param:
    name: str
    get: Callable[[], float]
    set: Callable[[float], None] | None
    doc: str
    param_type: int = PARAM_TYPE_REAL32
    low: float | None = None
    high: float | None = None


class ParamTable:
    """An ordered set of :class:`Param`, looked up by name or index."""

    def __init__(self, params: list[Param]) -> None:
        for p in params:
            if len(p.name) > 16:
                raise ValueError(f"parameter name {p.name!r} is longer than 16 characters")
        self._params = list(params)
        self._index = {p.name: i for i, p in enumerate(self._params)}

    def __len__(self) -> int:
        return len(self._params)

    def __iter__(self) -> Iterator[Param]:
        return iter(self._params)

    def index(self, name: str) -> int | None:
        return self._index.get(name)

    def at(self, index: int) -> Param | None:
        return self._params[index] if 0 <= index < len(self._params) else None

    def get(self, name: str) -> float:
        return float(self._params[self._index[name]].get())

    def set(self, name: str, value: float) -> bool:
        """Set a writable parameter; returns False if it is unknown or read-only."""
        i = self._index.get(name)
        setter = self._params[i].set if i is not None else None
        if setter is None:
            return False
        setter(float(value))
        return True
