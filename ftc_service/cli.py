"""The ``ftc`` command: one parser, subcommands registered by the modules that own them.

This module is the composition root of the project: it is the one place (with
:mod:`ftc_service.harness`) that names modules of every package. Each command module
exposes ``register(subparsers)``, which adds its parser and sets ``func`` to a
handler ``func(args) -> int`` (the exit code). Handlers import their heavy modules
lazily so that ``ftc --help`` stays fast.

Exit codes: 0 success, 1 the job ran and failed, 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# command modules, in the order they appear in ``ftc --help``
COMMAND_MODULES = (
    "mixers.cli",                     # ftc mixers build|show|list
    "sitl.cli",                       # ftc sitl
    "sitl.inject",                    # ftc inject
    "ftc_service.daemon_cli",         # ftc run
    "ftc_service.harness.simulate",   # ftc simulate
    "ftc_service.harness.demo",       # ftc demo
    "ftc_service.bench_cli",          # ftc bench allocation|plant|loop
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ftc",
        description="octo-ftc: fault-tolerant control for coaxial octorotors "
        "(Saied et al., IROS 2015).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("ftc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
