"""``ftc report DIR [--out DIR2] [--json]``: figures and a self-contained report.html.

``DIR`` is either a flight directory (``ftc simulate --out``, ``ftc demo --out``, or
``ftc run --log-dir`` with ``ftc sitl --log-dir`` pointing at the same directory):
:mod:`ftc_service.offline.report_flight` draws the paper's figures (residuals.png,
attitude.png, altitude.png, motors.png); or a campaign directory (``results.jsonl``):
:mod:`ftc_service.offline.report_campaign` draws survival.png, isolation.png, latency.png and
outcomes.png. Either way ``report.html`` embeds the PNGs (base64) beside the numbers.
Files go to ``--out`` (default: ``DIR`` itself). matplotlib runs headless (Agg).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["ReportError", "register", "report_directory"]


class ReportError(ValueError):
    """``DIR`` is neither a flight nor a campaign directory (exit code 2)."""


def report_directory(d: str | Path, out: str | Path | None = None) -> dict[str, Any]:
    """Write the report of flight or campaign directory ``d`` into ``out`` (default ``d``); what was written."""
    import matplotlib

    matplotlib.use("Agg")
    from ftc_service.offline.report_campaign import is_campaign_dir, report_campaign
    from ftc_service.offline.report_flight import is_flight_dir, report_flight

    d = Path(d)
    dest = Path(out) if out is not None else d
    if not d.is_dir():
        raise ReportError(f"{d} is not a directory")
    if is_campaign_dir(d):
        return report_campaign(d, dest)
    if is_flight_dir(d):
        return report_flight(d, dest)
    raise ReportError(f"{d} holds neither a flight's state.csv / series.csv nor a campaign's results.jsonl: give "
                      "the --out of ftc simulate / ftc demo / ftc campaign, or a --log-dir of ftc run and ftc sitl")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "report", help="figures (PNG) and a self-contained report.html of a flight or campaign directory",
        description="For a flight directory: residuals.png, attitude.png, altitude.png, motors.png "
        "(1000x600 px) and report.html; for a campaign directory: survival.png, isolation.png, latency.png "
        "(1000x600 px), outcomes.png (1000x1200 px) and report.html. Exit code 2 on a directory it cannot read.")
    parser.add_argument("dir", metavar="DIR", help="flight or campaign directory")
    parser.add_argument("--out", metavar="DIR2", help="where the files go [DIR]")
    parser.add_argument("--json", action="store_true", help="print what was written as JSON on stdout")
    parser.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    try:
        result = report_directory(args.dir, args.out)
    except ReportError as err:
        print(f"ftc report: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"ftc report: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"ftc report: wrote {result['report']} and {', '.join(result['figures'])} into {result['out']}",
              file=sys.stderr)
    return 0
