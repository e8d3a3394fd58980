"""``ftc sitl --ardupilot-json``: the JSON physics socket and the MAVLink side port in one loop.

One thread waits on both sockets (``select``, at most 0.1 s): a servo packet on the JSON
socket is handled by :class:`sitl.ardupilot_json.physics.JsonPhysics` and its reply sent
back to the sender's address; a datagram on the side port goes to
:class:`sitl.ardupilot_json.side_port.SidePort`. Nothing steps the plant but a new
servo frame: with ArduPilot silent, the plant's time stands still.
"""

from __future__ import annotations

import argparse
import json
import select
import socket
import sys
from collections.abc import Callable
from typing import Any, NamedTuple

from sitl.ardupilot_json.physics import JsonPhysics
from sitl.ardupilot_json.side_port import SidePort, carry_over
from sitl.plant import Plant

__all__ = ["JsonServer", "StartKit", "run"]


class StartKit(NamedTuple):
    """The start-up steps ``ftc sitl`` shares with this command (sitl/cli.py hands them over,
    so this package does not import the command that imports it)."""

    configure: Callable[[argparse.Namespace], tuple[Any, Any, Any, Any, int, Any]]
    open_io: Callable[[argparse.Namespace, Any], tuple[Any, Any, Any]]
    warm_up: Callable[[], None]
    serve: Callable[[Any, Any, Any, str], dict[str, Any]]
    refused: type[Exception]

class JsonServer:
    """The JSON physics and its side port on two sockets (see the module docstring).

    Parameters
    ----------
    physics
        The lockstep physics (owns the plant).
    json_sock
        The bound JSON socket.
    make_side
        Builds the side port of a plant (now, and again after an ArduPilot restart).
    stop_at_s
        Stop once the plant's time reaches this (s), or None.
    """

    def __init__(self, physics: JsonPhysics, json_sock: socket.socket, make_side: Callable[[Plant], SidePort],
                 stop_at_s: float | None = None) -> None:
        self.physics = physics
        self.json_sock = json_sock
        self._make_side = make_side
        self.side = make_side(physics.plant)
        self.stop_at_s = stop_at_s
        physics.on_restart = self._restarted

    def _restarted(self, plant: Plant) -> None:
        new = self._make_side(plant)
        carry_over(self.side, new)
        self.side = new

    def handle_json(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram on the JSON socket: step, reply to the sender, publish what fell due."""
        frames = self.physics.counters["frames"]
        reply = self.physics.handle(data)
        if reply is None:
            return
        try:
            self.json_sock.sendto(reply, addr)
        except OSError:
            self.physics.counters["replies_unsent"] = self.physics.counters.get("replies_unsent", 0) + 1
        if self.physics.counters["frames"] != frames:
            self.side.after_step()

    def done(self) -> bool:
        return self.stop_at_s is not None and self.physics.plant.t_s >= self.stop_at_s - 1e-9

    def serve(self, should_stop: Callable[[], bool] = lambda: False) -> None:
        """Run until ``should_stop()`` (checked at least every 0.1 s) or ``stop_at_s``."""
        side_sock = self.side.port.check_socket()
        self.side.clock.start()
        while not should_stop() and not self.done():
            ready, _, _ = select.select([self.json_sock, side_sock], [], [], 0.1)
            if self.json_sock in ready:
                try:
                    data, addr = self.json_sock.recvfrom(65535)
                except OSError:
                    data = b""
                if data:
                    self.handle_json(data, addr)
            if side_sock in ready:
                got = self.side.port.receive(0.0)
                if got is not None:
                    self.side.handle_datagram(got[0], got[1])
            self.side.housekeeping()

    def close(self) -> None:
        """Close both sockets."""
        self.json_sock.close()
        self.side.port.check_socket().close()

    def summary(self) -> dict[str, Any]:
        """The side port's summary (time, crash, link counters) with the JSON counters under ``json``."""
        return {**self.side.summary(), "json": self.physics.summary()}


def _open_json(text: str) -> socket.socket:
    """The bound JSON socket of ``--json-listen`` (ValueError / LinkConfigError if it cannot be)."""
    from ftc_link.endpoint import Mode, parse_endpoint
    from ftc_link.udp import open_udp_socket

    endpoint = parse_endpoint(text)
    if endpoint.mode is not Mode.UDPIN:
        raise ValueError(f"--json-listen {text}: the JSON physics listens on udpin:HOST:PORT")
    sock, _ = open_udp_socket(endpoint)
    return sock


def _build(args: argparse.Namespace, kit: StartKit) -> tuple[JsonServer, Any]:
    """The server and its logs (or None), from the options (raises on bad input)."""
    scenario, listen, key, first, seed, origin = kit.configure(args)
    if first.airframe.ardupilot is None:
        raise ValueError(f"airframe {first.airframe.name!r} has no [ardupilot] section (frame_class, "
                         "frame_type, motor_order): the JSON backend cannot map ArduPilot's outputs to its motors")
    if args.parachute_channel < 1 or args.parachute_channel > 32:
        raise ValueError(f"--parachute-channel {args.parachute_channel}: a servo channel 1-32")
    plants = [first]

    def make_plant() -> Plant:
        plant = plants.pop() if plants else Plant(first.airframe, first.config, seed=seed)
        if scenario:
            plant.schedule_scenario(scenario)
        return plant

    kit.warm_up()
    json_sock = _open_json(args.json_listen)
    try:
        side_sock, remote, logs = kit.open_io(args, listen)
    except Exception:
        json_sock.close()
        raise
    esc_hz = args.esc_telemetry_hz if args.esc_telemetry_hz is not None else (
        scenario.sitl.esc_telemetry_hz if scenario else 100.0)
    physics = JsonPhysics(make_plant, logs=logs, parachute_channel=args.parachute_channel)

    def make_side(plant: Plant) -> SidePort:
        return SidePort(plant, side_sock, esc_hz=esc_hz, signing_key=key, remote=remote, origin=origin,
                        inject_enabled=not args.no_inject, allow_inject_all=args.allow_inject_all,
                        peer_timeout_s=args.peer_timeout)
    return JsonServer(physics, json_sock, make_side, args.stop_at), logs


def run(args: argparse.Namespace, kit: StartKit) -> int:
    """``ftc sitl --ardupilot-json``: exit 1 if the vehicle crashed, 2 on bad input."""
    from ftc_link.errors import LinkConfigError
    from mixers.errors import MixersError
    from sitl.errors import SitlError
    from sitl.warmup import ensure_cache_dir

    ensure_cache_dir()
    try:
        server, logs = _build(args, kit)
    except (SitlError, MixersError, ValueError, LinkConfigError, kit.refused) as err:
        print(f"ftc sitl: {err}", file=sys.stderr)
        return 2
    j, m = server.json_sock.getsockname(), server.side.port.check_socket().getsockname()
    summary = kit.serve(server, server, logs, f"ftc sitl: ArduPilot JSON physics on udpin:{j[0]}:{j[1]}, "
                         f"MAVLink side port on udpin:{m[0]}:{m[1]} (lockstep, seed {server.physics.plant.seed}"
                         f"{', signed' if server.side.port.signed else ''})")
    print("ftc sitl: stopped " + json.dumps(summary), file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(summary))
    plant = server.physics.plant
    if plant.crashed:
        print(f"ftc sitl: the vehicle crashed ({plant.crash_reason})", file=sys.stderr)
        return 1
    return 0
