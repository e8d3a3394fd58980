"""The seam between the daemon and what flies: :class:`VehicleBackend`.

The daemon (:mod:`ftc_service.runtime.daemon`) composes the links, the input gate, the
control loop and the reports; a backend says what differs between vehicles:

- what it checks at start (:meth:`VehicleBackend.start`: ArduPilot's frame class, thrust
  curve, servo functions and mixer script; nothing for octo-ftc's own SITL), refusing
  with :class:`BackendRefused` (``ftc run`` exits with code 2);
- which streams it asks for (:meth:`VehicleBackend.stream_requests`, sent after the checks);
- which further messages it reads (:meth:`VehicleBackend.handlers`);
- whether an accepted ATTITUDE is a period and what the core gets with it
  (:meth:`VehicleBackend.admit`: ArduPilot's paired motor outputs);
- what leaves after the core's step (:meth:`VehicleBackend.after_step`: eight motor
  commands, or a mixer request when the failed set changed);
- what it sends at shutdown (:meth:`VehicleBackend.stop_packets`);
- the tasks of its own links (:meth:`VehicleBackend.side_tasks`: ArduPilot's optional ESC
  side link), run beside the daemon's.
"""

from __future__ import annotations

__all__ = ["BackendPort", "BackendRefused", "StreamRequest", "VehicleBackend"]

from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ftc_link.transport import Transport
from ftc_service.control.events import Event
from ftc_service.errors import ConfigError
from ftc_service.runtime import codec
from ftc_service.runtime.clock import WallClock
from ftc_service.runtime.inputs import InputGate


class BackendRefused(ConfigError):
    """The vehicle is not what the backend can work with (the message says what to change; exit code 2)."""


@dataclass(frozen=True, slots=True)
class StreamRequest:
    """One SET_MESSAGE_INTERVAL: message id and interval in whole microseconds."""

    msg_id: int
    interval_us: int


@dataclass(slots=True)
class BackendPort:
    """What a backend may use of the daemon: the vehicle link (at start nothing else reads
    it yet), the encoder, the wall clock, the log, the flight log (every packet sent or
    read goes to ``log_packet``), the reports (``report``: events.jsonl and STATUSTEXT) and
    the input gate (``gate``: ranges and times of what the backend reads itself)."""

    transport: Transport
    encoder: codec.Encoder
    clock: WallClock
    log: Callable[[str], None]
    log_packet: Callable[[bytes | bytearray], None]
    report: Callable[[Event], None]
    gate: InputGate | None = None


class VehicleBackend(Protocol):
    """What the daemon needs of a vehicle backend (module docstring)."""

    name: str

    async def start(self, port: BackendPort) -> None: ...
    def stream_requests(self) -> tuple[StreamRequest, ...]: ...
    def handlers(self) -> dict[str, Callable[[Any], None]]: ...
    def admit(self, t_s: float) -> bool: ...
    def after_step(self, t_s: float, controls: np.ndarray, out: Any) -> list[bytes]: ...
    def stop_packets(self, t_s: float, on_ground: bool) -> list[bytes]: ...
    def side_tasks(self) -> list[Coroutine[Any, Any, None]]: ...
