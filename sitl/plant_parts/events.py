"""The plant's truth events: who listens, and telling them."""

from __future__ import annotations

__all__ = ["Events", "Listener"]

from collections.abc import Callable
from typing import Any

Listener = Callable[[dict[str, Any]], None]


class Events:
    """The listeners of truth records (fault, clear, take-off, touchdown, crash, parachute)."""

    def __init__(self) -> None:
        self.listeners: list[Listener] = []

    def add(self, fn: Listener) -> None:
        self.listeners.append(fn)

    def emit(self, record: dict[str, Any]) -> None:
        for fn in self.listeners:
            fn(record)
