"""The options ``ftc sitl`` gains for the JSON backend (light: no plant imported to parse them)."""

from __future__ import annotations

import argparse

__all__ = ["DEFAULT_JSON_LISTEN", "add_arguments"]

DEFAULT_JSON_LISTEN = "udpin:127.0.0.1:9002"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options ``ftc sitl`` gains for the JSON backend."""
    parser.add_argument("--ardupilot-json", action="store_true",
                        help="be ArduPilot's JSON physics backend (arducopter -f json): one servo packet "
                        "on --json-listen = one plant step; --listen becomes the MAVLink side port "
                        "(HEARTBEAT, MAV_CMD_INJECT_FAILURE, ESC_TELEMETRY in ArduPilot's ESC numbering)")
    parser.add_argument("--json-listen", default=DEFAULT_JSON_LISTEN,
                        help="udpin:HOST:PORT of the JSON physics socket (with --ardupilot-json) [%(default)s]")
    parser.add_argument("--parachute-channel", type=int, default=9,
                        help="servo channel ArduPilot drives with SERVOn_FUNCTION 27 (parachute release); "
                        "read with a parachute fitted (with --ardupilot-json) [%(default)s]")
