"""The SITL vehicle's command server: COMMAND_LONG / COMMAND_INT, the parameter protocol,
fault injection and the parachute (part of :class:`sitl.endpoint.VehicleEndpoint`; the
rules are in its module docstring).

Every command is answered with COMMAND_ACK from the vehicle; a refusal that needs a
reason also gets a STATUSTEXT to the sender. While a controller is attached only it may
set :data:`CONTROLLER_PARAMS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mav

from sitl.params import ParamTable
from sitl.plant import Plant
from sitl.port import COMPONENT_ID, SYSTEM_ID, Address, SitlPort
from sitl.seat import ControllerSeat
from sitl.streams import StreamScheduler

__all__ = ["CONTROLLER_PARAMS", "CommandServer", "FAILURE_TYPES", "FAILURE_TYPE_PROP_LOSS", "whole"]

FAILURE_TYPE_PROP_LOSS = mav.FAILURE_TYPE_WRONG  # 4: spins, rpm healthy, no thrust
FAILURE_TYPES = {
    mav.FAILURE_TYPE_OK: "ok",
    mav.FAILURE_TYPE_OFF: "off",
    mav.FAILURE_TYPE_STUCK: "stuck",
    FAILURE_TYPE_PROP_LOSS: "prop_loss",
    mav.FAILURE_TYPE_SLOW: "partial",
}
#: Parameters that change how the attached controller is served (its period, its ESC
#: failsafe and silence timeouts, fault injection): while a controller is attached only
#: it may set them (a stranger's SITL_CTRL_DT = 1e-9 stalled the realtime physics and
#: crashed the vehicle; SITL_PEER_TMO = 0 would hand the motors to the next commander).
CONTROLLER_PARAMS = frozenset({"SITL_CTRL_DT", "SITL_CMD_TMO", "SITL_PEER_TMO", "SITL_INJECT_EN"})


def whole(x: float) -> int | None:
    """A float command parameter as an integer; None if it is NaN, infinite or fractional."""
    return int(x) if math.isfinite(x) and x == int(x) else None


class CommandServer:
    """Answers commands and parameter messages addressed to the vehicle.

    Parameters
    ----------
    plant, port, streams, seat
        The vehicle's parts the commands act on.
    heartbeat
        Sends the vehicle's HEARTBEAT to one peer (MAV_CMD_REQUEST_MESSAGE 0).
    inject_enabled, allow_inject_all
        Accept MAV_CMD_INJECT_FAILURE at all; and its instance 0 (all motors).
    """

    def __init__(self, plant: Plant, port: SitlPort, streams: StreamScheduler, seat: ControllerSeat,
                 heartbeat: Callable[[Address], None], *, inject_enabled: bool, allow_inject_all: bool) -> None:
        self.plant, self.port, self.streams, self.seat = plant, port, streams, seat
        self._heartbeat = heartbeat
        self.counters = port.counters
        self.inject_enabled = inject_enabled
        self.allow_inject_all = allow_inject_all
        self.params = ParamTable([])  # the endpoint sets the vehicle's table
        self._last_inject_key: tuple[object, ...] | None = None

    def for_us(self, m: mav.MAVLink_message) -> bool:
        ok = m.target_system in (0, SYSTEM_ID) and m.target_component in (0, COMPONENT_ID)
        if not ok:
            self.counters["not_for_us"] += 1
        return ok

    def dispatch(self, m: mav.MAVLink_message, mid: int, addr: Address) -> None:
        """Act on one accepted message that is not a motor command."""
        if mid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
            if self.for_us(m):
                self.command_long(m, addr)
        elif mid == mav.MAVLINK_MSG_ID_COMMAND_INT:
            if self.for_us(m):
                self.counters["unsupported_commands"] += 1
                self.ack(m, mav.MAV_RESULT_UNSUPPORTED, addr)
        elif mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self.for_us(m):
                for i in range(len(self.params)):
                    self.param_value(i, addr)
        elif mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self.for_us(m):
                index = m.param_index if m.param_index >= 0 else self.params.index(m.param_id)
                if index is not None:
                    self.param_value(index, addr)
        elif mid == mav.MAVLINK_MSG_ID_PARAM_SET:
            if self.for_us(m):
                self.param_set(m, addr)
        elif mid != mav.MAVLINK_MSG_ID_HEARTBEAT and getattr(m, "target_system", 0) not in (0, SYSTEM_ID):
            self.counters["not_for_us"] += 1

    def ack(self, m: mav.MAVLink_message, result: int, addr: Address) -> None:
        self.port.send(self.port.mav.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(),
                                                        m.get_srcComponent()), addr)

    def command_long(self, m: mav.MAVLink_message, addr: Address) -> None:
        if m.command == mav.MAV_CMD_INJECT_FAILURE:
            self.ack(m, self._inject(m, addr), addr)
        elif m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._set_message_interval(m, addr)
        elif m.command == mav.MAV_CMD_DO_PARACHUTE:
            self.ack(m, self._parachute(m, addr), addr)
        elif m.command == mav.MAV_CMD_REQUEST_MESSAGE:
            sid = whole(m.param1)
            if sid is not None and sid in self.streams.streams:
                self.ack(m, mav.MAV_RESULT_ACCEPTED, addr)
                for msg in self.streams.encode(sid):
                    self.port.send(msg, addr)
            elif sid == mav.MAVLINK_MSG_ID_HEARTBEAT:
                self.ack(m, mav.MAV_RESULT_ACCEPTED, addr)
                self._heartbeat(addr)
            else:
                self.ack(m, mav.MAV_RESULT_DENIED, addr)
        else:
            self.counters["unsupported_commands"] += 1
            self.ack(m, mav.MAV_RESULT_UNSUPPORTED, addr)

    def _set_message_interval(self, m: mav.MAVLink_message, addr: Address) -> None:
        streams = self.streams
        sid, interval_us = whole(m.param1), m.param2
        if sid is None or sid not in streams.streams or math.isnan(interval_us):
            self.ack(m, mav.MAV_RESULT_DENIED, addr)
            return
        if interval_us < 0:
            ns = 0
        elif interval_us == 0:
            ns = streams.streams[sid].default_ns
        elif math.isinf(interval_us):
            ns = 0
        else:
            ns = max(1, round(interval_us * 1e3))
        reason = streams.starves(sid, ns, (m.get_srcSystem(), m.get_srcComponent()))
        if reason:
            self.counters["stream_changes_refused"] += 1
            self.port.statustext(f"SITL: {reason}", mav.MAV_SEVERITY_WARNING, addr)
            self.ack(m, mav.MAV_RESULT_DENIED, addr)
            return
        streams.set_interval(sid, ns)
        self.ack(m, mav.MAV_RESULT_ACCEPTED, addr)

    def _parachute(self, m: mav.MAVLink_message, addr: Address) -> int:
        action = whole(m.param1)
        if action in (mav.PARACHUTE_DISABLE, mav.PARACHUTE_ENABLE):
            return mav.MAV_RESULT_ACCEPTED
        if action != mav.PARACHUTE_RELEASE:
            return mav.MAV_RESULT_DENIED
        if not self.seat.is_controller((m.get_srcSystem(), m.get_srcComponent()), addr):
            self.port.statustext("SITL: parachute release refused: only the controller may release it",
                                 mav.MAV_SEVERITY_WARNING, addr)
            return mav.MAV_RESULT_DENIED
        if m.confirmation > 0 and self.plant.parachute_released:
            return mav.MAV_RESULT_ACCEPTED   # a retransmission of the release
        ok, why = self.plant.release_parachute(source="mavlink")
        self.port.statustext(f"SITL: parachute {'released' if ok else 'not released: ' + why}",
                             mav.MAV_SEVERITY_CRITICAL if ok else mav.MAV_SEVERITY_WARNING)
        return mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED

    def _inject_refusal(self, m: mav.MAVLink_message, kind: str, motor: int | None) -> str | None:
        """Why MAV_CMD_INJECT_FAILURE ``m`` is DENIED, or None."""
        if not self.inject_enabled:
            return "SITL: fault injection disabled (SITL_INJECT_EN=0)"
        af = self.plant.airframe
        if motor is None or not 0 <= motor <= af.n_motors:
            return f"SITL: no motor {m.param3:g}: motor must be 1..{af.n_motors} on {af.name}, or 0 for all"
        if motor == 0 and not self.allow_inject_all:
            return "SITL: instance 0 (all motors) needs --allow-inject-all"
        if kind == "partial" and not 0.0 <= float(m.param4) <= 1.0:
            return f"SITL: effectiveness {float(m.param4):g} not in [0, 1]"
        return None

    def _inject(self, m: mav.MAVLink_message, addr: Address) -> int:
        if whole(m.param1) != mav.FAILURE_UNIT_SYSTEM_MOTOR or whole(m.param2) not in FAILURE_TYPES:
            self.counters["unsupported_commands"] += 1
            return mav.MAV_RESULT_UNSUPPORTED
        kind = FAILURE_TYPES[int(m.param2)]
        motor = whole(m.param3)
        refusal = self._inject_refusal(m, kind, motor)
        if refusal is not None or motor is None:
            self.port.statustext(refusal or "", mav.MAV_SEVERITY_WARNING, addr)
            return mav.MAV_RESULT_DENIED
        eff = float(m.param4) if kind == "partial" else None
        p5, p6 = float(m.param5), float(m.param6)
        if math.isnan(p5):  # unused (MAVSDK sends NaN): now
            p5, p6 = 0.0, 0.0 if math.isnan(p6) else p6
        at_s = p5 + p6 if p5 > 0 else 0.0
        if not (math.isfinite(p5) and math.isfinite(p6) and math.isfinite(at_s)):
            self.port.statustext(f"SITL: no time {at_s:g} to apply the fault at", mav.MAV_SEVERITY_WARNING, addr)
            return mav.MAV_RESULT_DENIED
        key = (m.get_srcSystem(), m.get_srcComponent(), kind, motor, eff, at_s)
        if m.confirmation > 0 and key == self._last_inject_key:
            return mav.MAV_RESULT_ACCEPTED  # a retransmission of a command already applied
        self._last_inject_key = key
        self.counters["faults_accepted"] += 1
        later = at_s > 0.0 and round(at_s * 1e9) > round(self.plant.t_s * 1e9)
        for each in (range(1, self.plant.airframe.n_motors + 1) if motor == 0 else (motor,)):  # instance 0: all (MAVLink)
            if later:
                self.plant.schedule_fault(at_s, each, kind, eff, source="mavlink")
            else:
                self.plant.inject_fault(each, kind, eff, source="mavlink", requested_t_s=at_s or None)
        return mav.MAV_RESULT_ACCEPTED

    def param_set(self, m: mav.MAVLink_message, addr: Address) -> None:
        name = m.param_id
        index = self.params.index(name)
        statustext = self.port.statustext
        if index is None:
            statustext(f"SITL: unknown parameter {name}", mav.MAV_SEVERITY_WARNING, addr)
            return
        if not math.isfinite(m.param_value):
            statustext(f"SITL: {name} needs a finite value", mav.MAV_SEVERITY_WARNING, addr)
            self.param_value(index, addr)
            return
        ctrl, src = self.seat.controller, (m.get_srcSystem(), m.get_srcComponent())
        if name in CONTROLLER_PARAMS and ctrl is not None and src != ctrl:
            self.counters["param_sets_refused"] += 1
            statustext(f"SITL: refused: {name} is set by controller {ctrl[0]}/{ctrl[1]} only",
                       mav.MAV_SEVERITY_WARNING, addr)
            self.param_value(index, addr)
            return
        self.streams.requester = src  # the stream setters ask starves() on behalf of this sender
        try:
            ok = self.params.set(name, m.param_value)
        except ValueError as err:
            statustext(f"SITL: {err}", mav.MAV_SEVERITY_WARNING, addr)
        else:
            if not ok:
                statustext(f"SITL: parameter {name} is read-only", mav.MAV_SEVERITY_WARNING, addr)
        finally:
            self.streams.requester = None
        self.param_value(index, addr)

    def param_value(self, index: int, to: Address) -> None:
        p = self.params.at(index)
        if p is not None:
            self.port.send(self.port.mav.param_value_encode(p.name.encode(), float(p.get()), mav.MAV_PARAM_TYPE_REAL32,
                                                            len(self.params), index), to)
