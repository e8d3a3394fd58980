"""A ground station for ArduCopter SITL, as the rig needs one: wait until it can arm,
GUIDED, arm, take off, hold, land, read parameters.

It speaks plain MAVLink through pymavlink's ``mavutil`` (a test harness, not the live
loop), with every wait bounded: a step that does not happen in time raises
:class:`PilotError` saying which and what the vehicle last said.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

__all__ = ["COPTER_MODES", "Pilot", "PilotError"]

#: ArduCopter's custom mode numbers (ArduCopter/mode.h).
COPTER_MODES = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}


class PilotError(RuntimeError):
    """A step of the flight did not happen within its bound (the message says which)."""


class Pilot:
    """One MAVLink connection to ArduPilot (``tcp:127.0.0.1:5760`` and the like)."""

    def __init__(self, url: str, *, source_system: int = 250, connect_timeout_s: float = 30.0) -> None:
        from pymavlink import mavutil

        self._mavutil = mavutil
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                self.link = mavutil.mavlink_connection(url, source_system=source_system, autoreconnect=True)
                break
            except OSError as err:  # the TCP port is not open yet
                if time.monotonic() > deadline:
                    raise PilotError(f"cannot connect to ArduPilot at {url}: {err}") from None
                time.sleep(0.2)
        self.texts: deque[str] = deque(maxlen=200)
        self.named: dict[str, float] = {}
        self.last: dict[str, Any] = {}

    # ----- receiving -----------------------------------------------------------------
    def _take(self, msg: Any) -> None:
        kind = msg.get_type()
        self.last[kind] = msg
        if kind == "STATUSTEXT":
            self.texts.append(str(msg.text))
        elif kind == "NAMED_VALUE_FLOAT":
            self.named[str(msg.name)] = float(msg.value)

    def wait(self, what: str, pred: Callable[[Any], bool], kinds: list[str], timeout_s: float) -> Any:
        """The first message of ``kinds`` for which ``pred`` holds; PilotError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.link.recv_match(blocking=True, timeout=min(0.2, max(0.0, deadline - time.monotonic())))
            if msg is None:
                continue
            self._take(msg)
            if msg.get_type() in kinds and pred(msg):
                return msg
        said = " | ".join(list(self.texts)[-5:]) or "nothing"
        seen = ", ".join(sorted(self.last)) or "none"
        if "LOCAL_POSITION_NED" in self.last:
            seen += f" (last LOCAL_POSITION_NED z {self.last['LOCAL_POSITION_NED'].z:.2f} m)"
        raise PilotError(f"ArduPilot: {what} did not happen within {timeout_s:g} s (last STATUSTEXTs: {said}; "
                         f"messages seen: {seen})")

    def pump(self, duration_s: float) -> None:
        """Read (and remember) whatever arrives for ``duration_s``."""
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            msg = self.link.recv_match(blocking=True, timeout=0.05)
            if msg is not None:
                self._take(msg)

    def vehicle_s(self) -> float | None:
        """ArduPilot's time (s) of the newest LOCAL_POSITION_NED or ATTITUDE heard (None: none yet)."""
        stamps = [m.time_boot_ms * 1e-3 for k, m in self.last.items() if k in ("LOCAL_POSITION_NED", "ATTITUDE")]
        return max(stamps) if stamps else None

    def pump_vehicle(self, duration_s: float, timeout_factor: float = 5.0) -> None:
        """Read until ArduPilot's clock has advanced ``duration_s``: a flight's pace is the
        vehicle's, whatever the host's load does to the simulation's speed."""
        start = self.vehicle_s()
        if start is None:
            self.pump(duration_s)
            return
        deadline = time.monotonic() + timeout_factor * duration_s + 5.0
        while (now := self.vehicle_s()) is not None and now - start < duration_s:
            if time.monotonic() > deadline:
                raise PilotError(f"ArduPilot's clock advanced {now - start:.1f} of {duration_s:g} s in "
                                 f"{timeout_factor * duration_s + 5.0:g} s of wall time")
            msg = self.link.recv_match(blocking=True, timeout=0.05)
            if msg is not None:
                self._take(msg)

    # ----- commands --------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int:
        """COMMAND_LONG and its COMMAND_ACK result (0 accepted)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.link.mav.command_long_send(self.link.target_system, self.link.target_component, command, 0, *p)
        ack = self.wait(f"COMMAND_ACK of command {command}", lambda m: m.command == command,
                        ["COMMAND_ACK"], timeout_s)
        return int(ack.result)

    def wait_heartbeat(self, timeout_s: float = 60.0) -> None:
        hb = self.wait("a vehicle HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.type != 6,
                       ["HEARTBEAT"], timeout_s)
        self.link.target_system, self.link.target_component = hb.get_srcSystem(), hb.get_srcComponent()

    def request_rate(self, message_id: int, rate_hz: float) -> None:
        """SET_MESSAGE_INTERVAL (MAV_CMD 511) for one message."""
        self.command(511, float(message_id), 1e6 / rate_hz)

    def param(self, name: str, timeout_s: float = 5.0) -> float:
        self.link.mav.param_request_read_send(self.link.target_system, self.link.target_component,
                                              name.encode(), -1)
        msg = self.wait(f"PARAM_VALUE {name}", lambda m: m.param_id == name, ["PARAM_VALUE"], timeout_s)
        return float(msg.param_value)

    def set_param(self, name: str, value: float, timeout_s: float = 5.0) -> None:
        self.link.mav.param_set_send(self.link.target_system, self.link.target_component, name.encode(),
                                     float(value), 9)
        self.wait(f"PARAM_VALUE {name} = {value:g}",
                  lambda m: m.param_id == name and abs(m.param_value - value) < 1e-6 * max(1.0, abs(value)),
                  ["PARAM_VALUE"], timeout_s)

    def set_mode(self, mode: str, timeout_s: float = 5.0) -> None:
        number = COPTER_MODES[mode]
        self.link.mav.set_mode_send(self.link.target_system, 1, number)
        self.wait(f"mode {mode}", lambda m: m.get_srcComponent() == 1 and m.custom_mode == number,
                  ["HEARTBEAT"], timeout_s)

    def wait_ready_to_fly(self, timeout_s: float = 180.0) -> None:
        """Until the EKF has an absolute horizontal position (EKF_STATUS_REPORT flags:
        POS_HORIZ_ABS set, CONST_POS_MODE clear), then GUIDED: take-off needs both."""
        self.request_rate(193, 4.0)  # EKF_STATUS_REPORT
        self.wait("an EKF position", lambda m: bool(m.flags & 16) and not m.flags & 128,
                  ["EKF_STATUS_REPORT"], timeout_s)
        self.request_rate(32, 20.0)  # LOCAL_POSITION_NED, for the take-off and landing waits
        self.set_mode("GUIDED")

    def arm(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.command(400, 1.0) != 0:  # MAV_CMD_COMPONENT_ARM_DISARM
            if time.monotonic() > deadline:
                said = " | ".join(list(self.texts)[-5:])
                raise PilotError(f"ArduPilot refused to arm for {timeout_s:g} s: {said}")
            self.pump(1.0)
        self.wait("the armed flag", lambda m: m.get_srcComponent() == 1 and bool(m.base_mode & 128),
                  ["HEARTBEAT"], timeout_s)

    def takeoff(self, altitude_m: float, timeout_s: float = 60.0, tolerance_m: float = 0.5) -> None:
        """MAV_CMD_NAV_TAKEOFF, then wait until the height is within ``tolerance_m`` of ``altitude_m``."""
        for _ in range(5):  # refused while the motors still spool up after arming
            result = self.command(22, 0, 0, 0, 0, 0, 0, float(altitude_m))
            if result == 0:
                break
            self.pump(0.5)
        else:
            said = " | ".join(list(self.texts)[-5:]) or "nothing"
            raise PilotError(f"ArduPilot refused NAV_TAKEOFF (result {result}); last STATUSTEXTs: {said}")
        self.wait(f"reaching {altitude_m:g} m", lambda m: -m.z >= altitude_m - tolerance_m,
                  ["LOCAL_POSITION_NED"], timeout_s)
