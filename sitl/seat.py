"""Who commands the SITL vehicle's motors, and the ESC failsafe when commands stop (part
of :class:`sitl.endpoint.VehicleEndpoint`).

Motor commands are accepted from one controller (system, component) at a time: the first
that commands the vehicle, until it has been silent for ``peer_timeout_s``; others are
refused and counted (``motor_commands_refused``). The controller's ids from a new address
take over only after its own address has been silent :data:`ADDRESS_HANDOFF_S`. In
realtime, when commands stop for ``command_timeout_s`` the ESCs stop the motors.

Fencing (a hot standby, docs/daemon.md "Hot standby"): a controller claims the seat with
COMMAND_LONG :data:`MAV_CMD_FTC_TAKE_SEAT` (param1 = its term, a number that grows with
every takeover). A claim with a higher term than the seat's takes the seat at once, from
whatever address; a claim with a term not higher is refused (COMMAND_ACK denied). While
a term holds the seat, motor commands from any other address are refused
(``motor_commands_fenced``), however long the holder has been silent short of
``peer_timeout_s``, and the refused address is told so once a second by STATUSTEXT
``FTC seat: refused, term N holds the seat``: a paused controller that wakes after its
standby took over cannot command again (split brain: the lower term is refused).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sitl.plant import Plant
from sitl.port import Address

__all__ = ["ADDRESS_HANDOFF_S", "Controller", "ControllerSeat", "MAV_CMD_FTC_TAKE_SEAT"]

Controller = tuple[int, int]  # (system, component)
#: The controller's ids from a new address take over only after its own address has been
#: silent this long (wall s): a restarted controller (a new UDP port) needs longer than this
#: to start, a stranger forging the ids while the controller commands is refused.
ADDRESS_HANDOFF_S = 0.1
#: COMMAND_LONG command id of a seat claim (MAV_CMD_USER_1; param1 = the claimant's term).
MAV_CMD_FTC_TAKE_SEAT = 31010


class ControllerSeat:
    """The attached controller, when it was last heard, and the ESC failsafe.

    Parameters
    ----------
    plant
        Takes the accepted motor commands (and zeros from the failsafe).
    counters
        The endpoint's counters (``motor_commands``, ``motor_commands_refused``).
    record, log
        Write one truth-log event; print one line for the operator.
    """

    def __init__(self, plant: Plant, counters: dict[str, int], record: Callable[[dict[str, Any]], None],
                 log: Callable[[str], None], *, command_timeout_s: float, peer_timeout_s: float) -> None:
        self.plant = plant
        self.counters = counters
        self._record = record
        self._log = log
        self.command_timeout_s = command_timeout_s
        self.peer_timeout_s = peer_timeout_s
        self.controller: Controller | None = None
        self.heard_s = 0.0  # wall time the controller was last heard (from its address)
        self.addr: Address | None = None
        self._last_command_wall: float | None = None
        self._failsafe = False
        self.term = 0  # the highest term that claimed the seat (0: no claim, no fencing)
        self.tell: Callable[[str, Address], None] | None = None  # STATUSTEXT to one address
        self._told: dict[Address, float] = {}

    def claim(self, src: Controller, term: int, now: float, addr: Address) -> bool:
        """A seat claim with ``term``: taken if higher than the seat's, else refused (the
        holder's own claim again, repeated once a second, is just heard)."""
        if term == self.term and src == self.controller and addr == self.addr:
            self.heard_s = now
            return True
        if term <= self.term:
            self.counters["seat_claims_refused"] = self.counters.get("seat_claims_refused", 0) + 1
            self._record({"kind": "seat_claim_refused", "term": term, "seat_term": self.term,
                          "address": f"{addr[0]}:{addr[1]}"})
            return False
        self._record({"kind": "seat_taken", "term": term, "system": src[0], "component": src[1],
                      "address": f"{addr[0]}:{addr[1]}", "previous_term": self.term})
        self._log(f"ftc sitl: seat taken by {src[0]}/{src[1]} at {addr[0]}:{addr[1]} with term {term}")
        self.term = term
        self.controller = src
        self.addr = addr
        self.heard_s = now
        return True

    def _fenced(self, now: float, addr: Address) -> bool:
        """Refuse (and tell, once a second) a command from another address than the term's."""
        self.counters["motor_commands_fenced"] = self.counters.get("motor_commands_fenced", 0) + 1
        self.counters["motor_commands_refused"] += 1
        if self.tell is not None and now - self._told.get(addr, -1e9) >= 1.0:
            self._told[addr] = now
            self._record({"kind": "seat_fenced", "address": f"{addr[0]}:{addr[1]}", "term": self.term})
            self.tell(f"FTC seat: refused, term {self.term} holds the seat", addr)
        return False

    def is_controller(self, src: Controller, addr: Address) -> bool:
        return src == self.controller and addr == self.addr

    def take(self, src: Controller, now: float, addr: Address) -> bool:
        """Whether ``src`` may command the motors: it is the controller, or there is none
        (then it becomes the controller), or the controller has been silent too long."""
        ctrl = self.controller
        if self.term and ctrl is not None and addr != self.addr and now - self.heard_s <= self.peer_timeout_s:
            return self._fenced(now, addr)
        if ctrl == src:
            if addr != self.addr:
                # the controller's ids from another address: a stranger forging them while
                # the controller flies, or the controller restarted on a new port (which
                # takes longer than ADDRESS_HANDOFF_S to start, while the old one is silent)
                if now - self.heard_s <= ADDRESS_HANDOFF_S:
                    self.counters["motor_commands_refused"] += 1
                    return False
                self._record({"kind": "controller_moved", "system": src[0], "component": src[1],
                              "silent_s": round(now - self.heard_s, 3)})
                self._log(f"ftc sitl: controller {src[0]}/{src[1]} now at {addr[0]}:{addr[1]}")
            self.heard_s = now
            self.addr = addr
            return True
        if ctrl is not None and now - self.heard_s <= self.peer_timeout_s:
            self.counters["motor_commands_refused"] += 1
            return False
        if ctrl is not None:
            self._record({"kind": "controller_released", "system": ctrl[0], "component": ctrl[1],
                          "silent_s": round(now - self.heard_s, 3)})
        self.controller = src
        self.heard_s = now
        self.addr = addr
        self._record({"kind": "controller", "system": src[0], "component": src[1]})
        self._log(f"ftc sitl: controller {src[0]}/{src[1]} at {addr[0]}:{addr[1]}")
        return True

    def command(self, controls: Sequence[float], now: float, src: Controller, addr: Address) -> bool:
        """Apply one motor command if ``src`` may command; whether it was applied."""
        if not self.take(src, now, addr):
            return False
        self.counters["motor_commands"] += 1
        self.plant.set_command(controls)
        self._last_command_wall = now
        if self._failsafe:
            self._failsafe = False
            self._record({"kind": "esc_failsafe_cleared"})
        return True

    def release_if_silent(self, now: float) -> None:
        """Let go of a controller silent for more than ``peer_timeout_s``."""
        ctrl = self.controller
        if ctrl is not None and now - self.heard_s > self.peer_timeout_s:
            self.controller = None
            self.term = 0  # the holder is gone: no fencing until the next claim
            self._record({"kind": "controller_released", "system": ctrl[0], "component": ctrl[1],
                          "silent_s": round(now - self.heard_s, 3)})

    def check_failsafe(self, now: float) -> None:
        """Realtime: stop the motors when commands stopped ``command_timeout_s`` ago."""
        if (not self._failsafe and self._last_command_wall is not None
                and now - self._last_command_wall > self.command_timeout_s):
            self._failsafe = True
            self.plant.set_command(np.zeros(self.plant.airframe.n_motors))
            self._record({"kind": "esc_failsafe", "timeout_s": self.command_timeout_s})
