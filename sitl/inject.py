"""``ftc inject``: send MAV_CMD_INJECT_FAILURE to a vehicle and wait for its COMMAND_ACK.

With ``--at T`` the command waits, watching the vehicle's time in its telemetry
(ATTITUDE / LOCAL_POSITION_NED time_boot_ms, HIGHRES_IMU time_usec), until the vehicle is
``--lead`` seconds before T, then sends the command with param5 + param6 = T: the
octo-ftc SITL applies it at exactly simulated time T (at once if T is already past;
its truth log records when it really applied). Other vehicles ignore param5.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import time

__all__ = ["register", "run"]

TYPES = {"ok": 0, "off": 1, "stuck": 2, "prop_loss": 4, "partial": 5}
RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed",
           5: "in progress", 6: "cancelled"}


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    parser = subparsers.add_parser(
        "inject", help="inject a motor failure into a vehicle (MAV_CMD_INJECT_FAILURE)",
        description="Send MAV_CMD_INJECT_FAILURE (420) for one motor and wait for the ACK. "
        "Exit code 0 when accepted, 1 when denied, unsupported or unanswered, 2 on bad usage.")
    parser.add_argument("--motor", type=int, required=True, help="motor number, 1..n of --airframe")
    parser.add_argument("--airframe", default="coax_octo_paper", metavar="NAME|FILE",
                        help="the vehicle's airframe, for the range of --motor [%(default)s]")
    parser.add_argument("--type", default="off", choices=list(TYPES),
                        help="failure type: off (1), stuck (2), partial (5 = FAILURE_TYPE_SLOW, "
                        "with --effectiveness), prop_loss (4 = FAILURE_TYPE_WRONG), ok (0, clears) [%(default)s]")
    parser.add_argument("--effectiveness", type=float, help="remaining thrust fraction 0-1 (partial only)")
    parser.add_argument("--connect", default="udpout:127.0.0.1:14560", help="vehicle address [%(default)s]")
    parser.add_argument("--at", type=float, metavar="SIM_TIME_S",
                        help="apply at this vehicle time (s): wait for it in the telemetry")
    parser.add_argument("--lead", type=float, default=0.5,
                        help="with --at, send this many vehicle seconds early [%(default)s]")
    parser.add_argument("--timeout", type=float, default=3.0,
                        help="wall seconds without any answer before giving up [%(default)s]")
    parser.add_argument("--retries", type=int, default=3, help="resends while no ACK comes [%(default)s]")
    parser.add_argument("--target-system", type=int, default=1, help="0-255 [%(default)s]")
    parser.add_argument("--target-component", type=int, default=1, help="0-255 [%(default)s]")
    parser.add_argument("--signing-key-file", metavar="FILE",
                        help="sign the link (MAVLink 2) with the passphrase on this file's first line; "
                        "answers must then be signed with the same key")
    parser.add_argument("--json", action="store_true", help="print the outcome as JSON on stdout")
    parser.set_defaults(func=run)


def _fail(args, text: str, code: int, **extra) -> int:
    print(f"ftc inject: {text}", file=sys.stderr)
    if args.json:
        print(json.dumps({"motor": args.motor, "type": args.type, "result": extra.pop("result", "error"),
                          "message": text, **extra}))
    return code


def _vehicle_time(msg) -> float | None:
    if msg.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
        return msg.time_boot_ms / 1e3
    if msg.get_type() == "HIGHRES_IMU":
        return msg.time_usec / 1e6
    return None


def run(args: argparse.Namespace) -> int:
    import asyncio

    from ftc_link.endpoint import parse_endpoint
    from ftc_link.errors import LinkConfigError
    from ftc_link.signing import load_key_file

    from mixers.airframe import load_airframe
    from mixers.errors import MixersError

    try:
        af = load_airframe(args.airframe)
    except MixersError as err:
        return _fail(args, f"--airframe: {err}", 2)
    if not 1 <= args.motor <= af.n_motors:
        return _fail(args, f"no motor {args.motor}: motor must be 1..{af.n_motors} on {af.name}", 2)
    if args.type == "partial":
        if args.effectiveness is None or not 0.0 <= args.effectiveness <= 1.0:
            return _fail(args, "--type partial needs --effectiveness between 0 and 1", 2)
    elif args.effectiveness is not None:
        return _fail(args, "--effectiveness applies to --type partial only", 2)
    if args.at is not None and not (math.isfinite(args.at) and args.at >= 0):
        return _fail(args, "--at needs a vehicle time >= 0 (s)", 2)
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        return _fail(args, "--timeout needs a time > 0 (wall s)", 2)
    if not (math.isfinite(args.lead) and args.lead >= 0):
        return _fail(args, "--lead needs a time >= 0 (vehicle s)", 2)
    if args.retries < 0:
        return _fail(args, "--retries needs a count >= 0", 2)
    for flag, value in (("--target-system", args.target_system), ("--target-component", args.target_component)):
        if not 0 <= value <= 255:
            return _fail(args, f"{flag} {value}: a MAVLink id is 0-255", 2)
    try:
        endpoint = parse_endpoint(args.connect)
        key = load_key_file(args.signing_key_file) if args.signing_key_file else None
    except LinkConfigError as err:
        return _fail(args, str(err), 2)
    return asyncio.run(_session(args, endpoint, key))


async def _session(args: argparse.Namespace, endpoint, key: bytes | None) -> int:
    """Open the link (signed with ``key`` if given), exchange, close; the exit code."""
    from ftc_link.errors import LinkConfigError
    from ftc_link.transport import open_transport

    try:
        link = await open_transport(endpoint, signing_key=key)
    except LinkConfigError as err:
        return _fail(args, str(err), 2)
    try:
        return await _exchange(args, link, str(endpoint))
    finally:
        link.close()


class _Chat:
    """The ground station's side of ``link``: its packer, heartbeats, a receive without display-only
    messages, and what was heard so far (the last vehicle time, the STATUSTEXTs)."""

    def __init__(self, link) -> None:
        from pymavlink.dialects.v20 import common as mav

        self.link = link
        self.mav = mav
        self.packer = mav.MAVLink(None, srcSystem=255, srcComponent=mav.MAV_COMP_ID_MISSIONPLANNER)
        self.vehicle_t: float | None = None
        self.texts: list[str] = []

    def send(self, msg) -> None:
        self.link.send_nowait(msg.pack(self.packer))  # signed by the link when it has a key

    def heartbeat(self) -> None:
        mav = self.mav
        self.send(self.packer.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                               mav.MAV_STATE_ACTIVE))

    async def receive(self, timeout_s: float = 0.1) -> list:
        import asyncio

        from ftc_link.framing import is_display_only

        try:
            first = await asyncio.wait_for(self.link.recv(), timeout_s)
        except asyncio.TimeoutError:
            return []
        out = [first]
        while (m := self.link.recv_nowait()) is not None:
            out.append(m)
        return [m for m in out if not is_display_only(m)]

    def note_time(self, msg) -> None:
        t = _vehicle_time(msg)
        if t is not None:
            self.vehicle_t = t


async def _wait_for_at(args: argparse.Namespace, chat: _Chat, where: str) -> int | None:
    """Heartbeat and listen until the vehicle time is ``--lead`` before ``--at``; None then, or the
    exit code when the vehicle falls silent for ``--timeout``."""
    last_heard = last_beat = time.monotonic()
    while chat.vehicle_t is None or chat.vehicle_t < args.at - args.lead:
        now = time.monotonic()
        if now - last_beat >= 1.0:
            chat.heartbeat()
            last_beat = now
        msgs = await chat.receive()
        if msgs:
            last_heard = now
        elif now - last_heard > args.timeout:
            return _fail(args, f"no telemetry from {where} for {args.timeout:g} s "
                         "(is `ftc sitl` running there?)", 1, result="no answer", vehicle_t_s=chat.vehicle_t)
        for m in msgs:
            chat.note_time(m)
    return None


def _answered(args: argparse.Namespace, chat: _Chat, ack) -> int:
    """Report the vehicle's COMMAND_ACK ``ack``; the exit code (0: accepted)."""
    mav = chat.mav
    result = RESULTS.get(ack.result, str(ack.result))
    outcome = {"motor": args.motor, "type": args.type, "result": result,
               "at_s": args.at, "vehicle_t_s": chat.vehicle_t}
    if ack.result == mav.MAV_RESULT_ACCEPTED:
        when = f"at t={args.at:g} s" if args.at is not None else "now"
        print(f"ftc inject: motor {args.motor} {args.type} accepted ({when})", file=sys.stderr)
        if args.json:
            print(json.dumps(outcome))
        return 0
    texts = chat.texts
    reason = f": {texts[-1]}" if texts else ""
    hint = " (injection disabled? check SITL_INJECT_EN)" if ack.result == mav.MAV_RESULT_DENIED \
        and not texts else ""
    return _fail(args, f"the vehicle answered {result.upper()}{reason}{hint}", 1,
                 result=result, vehicle_t_s=chat.vehicle_t)


async def _command(args: argparse.Namespace, chat: _Chat, where: str) -> int:
    """Send MAV_CMD_INJECT_FAILURE, resending while no ACK comes; the exit code."""
    mav = chat.mav
    at = float(args.at) if args.at is not None else 0.0
    at32 = float(struct.unpack("<f", struct.pack("<f", at))[0])
    effectiveness = float(args.effectiveness) if args.effectiveness is not None else 0.0
    for attempt in range(args.retries + 1):
        chat.send(chat.packer.command_long_encode(
            args.target_system, args.target_component, mav.MAV_CMD_INJECT_FAILURE, attempt,
            mav.FAILURE_UNIT_SYSTEM_MOTOR, TYPES[args.type], args.motor, effectiveness, at32, at - at32, 0.0))
        deadline = time.monotonic() + args.timeout / (args.retries + 1)
        while time.monotonic() < deadline:
            for m in await chat.receive(max(0.001, min(0.1, deadline - time.monotonic()))):
                chat.note_time(m)
                if m.get_type() == "STATUSTEXT":
                    chat.texts.append(m.text)
                if m.get_type() == "COMMAND_ACK" and m.command == mav.MAV_CMD_INJECT_FAILURE:
                    return _answered(args, chat, m)
    signed = " (signed: does the vehicle have the same key?)" if getattr(chat.link, "signed", False) else ""
    return _fail(args, f"no COMMAND_ACK from {where} after {args.retries + 1} tries "
                 f"({args.timeout:g} s); is the vehicle there?{signed}", 1, result="no answer",
                 vehicle_t_s=chat.vehicle_t)


async def _exchange(args: argparse.Namespace, link, where: str) -> int:
    """Send the command (after waiting for ``--at``) on ``link``; the exit code."""
    chat = _Chat(link)
    chat.heartbeat()
    if args.at is not None:
        code = await _wait_for_at(args, chat, where)
        if code is not None:
            return code
    return await _command(args, chat, where)
