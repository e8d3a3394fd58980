"""Events of the fault-tolerant controller (``events.jsonl``; docs/core.md, "Events")."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

__all__ = ["Event", "EventLog", "read_events"]


@dataclass(frozen=True, slots=True)
class Event:
    """One thing the service noticed or did, at vehicle time ``t_s``.

    ``kind`` is one of ``fault_detected``, ``fault_isolated``, ``mixer_switched``,
    ``degraded_mode``, ``emergency_mode``, ``mode_changed``, ``telemetry_lost``,
    ``telemetry_restored``, ``isolation_rejected``, ... ; ``motor`` and ``failed``
    (the known failed set after the event) are filled where they apply, ``source``
    says which channel (``observer`` or ``esc``) produced a detection or isolation.
    """

    t_s: float
    kind: str
    motor: int | None = None
    failed: tuple[int, ...] = ()
    source: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"t_s": round(self.t_s, 6), "kind": self.kind}
        if self.motor is not None:
            d["motor"] = self.motor
        d["failed"] = list(self.failed)
        if self.source is not None:
            d["source"] = self.source
        d.update(self.extra)
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=False)


class EventLog:
    """Append events to a JSONL file, flushed after every line (readable after a kill)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] | None = path.open("a", encoding="utf-8")

    def write(self, event: Event) -> None:
        if self._fh is None:
            raise ValueError(f"event log {self.path} is closed")
        self._fh.write(event.to_json() + "\n")
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> "EventLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_events(path: Path) -> list[dict[str, Any]]:
    """Read an ``events.jsonl`` (or ``truth.jsonl``) file; a torn last line is skipped."""
    out: list[dict[str, Any]] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
