"""The ``ftc`` command: one parser, subcommands registered by the modules that own them.

This module is the composition root of the project: it is the one place (with
:mod:`ftc_service.harness`) that names modules of every package. Each command module
exposes ``register(subparsers)``, which adds its parser and sets ``func`` to a
handler ``func(args) -> int`` (the exit code). Handlers import their heavy modules
lazily so that ``ftc --help`` stays fast.

Dispatch is lazy too: when the first argument names a command, only that command's
module is imported, so ``ftc run`` (whose start-up is part of a restart in flight)
never imports the SITL, the harness or the benchmarks.

Exit codes: 0 success, 1 the job ran and failed, 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from typing import Any

__all__ = ["build_parser", "main"]

# command name -> the module that registers it, in the order of ``ftc --help``
COMMANDS = {
    "mixers": "mixers.cli",                       # ftc mixers build|show|list
    "sitl": "sitl.cli",                           # ftc sitl
    "inject": "sitl.inject",                      # ftc inject
    "run": "ftc_service.runtime.daemon_cli",     # ftc run
    "simulate": "ftc_service.harness.simulate",   # ftc simulate
    "demo": "ftc_service.harness.demo",           # ftc demo
    "campaign": "ftc_service.harness.campaign",   # ftc campaign SPEC --out DIR
    "report": "ftc_service.offline.report",         # ftc report DIR
    "ardupilot": "ftc_service.harness.ardupilot.cli",  # ftc ardupilot compare
    "bench": "ftc_service.bench_cli",             # ftc bench allocation|plant|flood|loop|reconfigure|restart
    "keygen": "ftc_link.keygen_cli",              # ftc keygen FILE
}
COMMAND_MODULES = tuple(COMMANDS.values())


def _terminal_columns() -> int:
    """The terminal's width as :func:`shutil.get_terminal_size` finds it: ``COLUMNS``, else
    the size of stdout's terminal, else 80."""
    try:
        columns = int(os.environ.get("COLUMNS", "0"))
    except ValueError:
        columns = 0
    if columns <= 0:
        try:
            columns = os.get_terminal_size(sys.__stdout__.fileno()).columns if sys.__stdout__ else 0
        except (AttributeError, ValueError, OSError):
            columns = 0
    return columns or 80


class _HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, given the terminal's width so that it does not import
    :mod:`shutil` for it: argparse makes a formatter for every ``add_argument`` (to check
    its metavar), and shutil (with bz2 and lzma) is about 3 ms of ``ftc run``'s start-up,
    part of a restart in flight (docs/daemon.md, "Start-up")."""

    def __init__(self, prog: str, indent_increment: int = 2, max_help_position: int = 24,
                 width: int | None = None) -> None:
        super().__init__(prog, indent_increment, max_help_position,
                         _terminal_columns() - 2 if width is None else width)


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose default formatter is :class:`_HelpFormatter`; also the class
    of every command's parser."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``ftc`` parser; with ``argv`` whose first item is a command, only that command's."""
    first = argv[0] if argv else None
    modules = [COMMANDS[first]] if first in COMMANDS else COMMAND_MODULES
    parser = _Parser(
        prog="ftc",
        description="octo-ftc: fault-tolerant control for coaxial octorotors "
        "(Saied et al., IROS 2015).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=_Parser)
    for name in modules:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("ftc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
