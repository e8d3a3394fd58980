"""The SITL's own parameters, served by the MAVLink parameter protocol.

A parameter is a name (at most 16 characters, MAVLink's limit), a getter and an
optional setter; read-only parameters (counters, the seed) have no setter. All are
sent as MAV_PARAM_TYPE_REAL32.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

__all__ = ["Param", "ParamTable"]


@dataclass(frozen=True, slots=True)
class Param:
    name: str
    get: Callable[[], float]
    set: Callable[[float], None] | None
    doc: str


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
        setter = None if i is None else self._params[i].set
        if setter is None:
            return False
        setter(float(value))
        return True
