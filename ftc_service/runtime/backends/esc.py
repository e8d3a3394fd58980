"""ArduPilot's ESC telemetry (rpm) in the airframe's numbering, from the vehicle link or a side link.

ESC_TELEMETRY_1_TO_4 / 5_TO_8 number ESCs as ArduPilot does: ESC k is ArduPilot motor k,
which drives airframe motor ``airframe.ardupilot.motor_order[k - 1]``. On real hardware
ArduPilot relays its DShot / BLHeli telemetry on its own link; with JSON physics it sends
none, and octo-ftc's physics process publishes the plant's rpm on its own MAVLink port
instead (the ``esc_telemetry_link`` setting: a second link the daemon reads, sending a
HEARTBEAT each second so that the port streams to it). The messages carry no time: a half
is stamped with the vehicle time of the last ATTITUDE, both halves of one stamp are joined,
checked by the input gate (rpm range, one sample per stamp) and handed to the core.
"""

from __future__ import annotations

__all__ = ["EscJoiner"]

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ftc_link.dialect import decode_esc_telemetry
from ftc_service.control.telemetry import EscSample
from ftc_service.runtime.inputs import InputGate


class EscJoiner:
    """Halves of ArduPilot's ESC telemetry -> one :class:`EscSample` per stamp, airframe numbering.

    Parameters
    ----------
    motor_order:
        ``airframe.ardupilot.motor_order``.
    gate:
        The daemon's input gate (ranges and times, drops counted there).
    now_s:
        The vehicle time of the last ATTITUDE (None before the first).
    wall_s:
        The wall time now (the gate's clock check).
    sink:
        The core's ``on_esc``.
    """

    def __init__(self, motor_order: Sequence[int], gate: InputGate, now_s: Callable[[], float | None],
                 wall_s: Callable[[], float], sink: Callable[[EscSample], None]) -> None:
        self.motor_order = tuple(motor_order)
        self.gate = gate
        self.now_s = now_s
        self.wall_s = wall_s
        self.sink = sink
        self.malformed = 0
        self.joined = 0
        self._rpm = np.zeros(8)
        self._current = np.zeros(8)
        self._half_t: list[float | None] = [None, None]

    def on_message(self, msg: Any) -> None:
        """One ESC_TELEMETRY_1_TO_4 or _5_TO_8 (decoded or raw)."""
        tel = decode_esc_telemetry(msg)
        if tel is None:
            self.malformed += 1
            return
        t_s = self.now_s()
        if t_s is None or not self.gate.esc_half(t_s, tel.index, tel.rpm, self.wall_s(), tel.current_a):
            return
        half = 0 if tel.index < 4 else 1
        for i in range(4):
            motor = self.motor_order[tel.index + i]   # ArduPilot ESC index+i+1 -> airframe motor
            self._rpm[motor - 1] = tel.rpm[i]
            self._current[motor - 1] = tel.current_a[i]
        self._half_t[half] = t_s
        if self._half_t[0] == self._half_t[1] == t_s:
            sample = EscSample(t_s, self._rpm.copy(), self._current.copy())
            if self.gate.esc(sample):
                self.joined += 1
                self.sink(sample)
