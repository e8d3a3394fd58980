"""``ftc bench allocation|plant|flood|loop|fuzz|reconfigure|restart|detect|campaign|simulate|arm-loss|standin|holdout``: benchmark figures as one JSON document on stdout.

Each benchmark lives beside the code it measures and registers its own sub-parser
(``register(bench_subparsers)``), returning a handler that prints the JSON document.
"""

from __future__ import annotations

import argparse
import importlib

__all__ = ["register"]

BENCH_MODULES = (
    "mixers.bench",                    # ftc bench allocation
    "sitl.bench",                      # ftc bench plant
    "ftc_service.harness.bench_loop",  # ftc bench loop
    "ftc_service.harness.bench_fuzz",  # ftc bench fuzz
    "ftc_service.harness.bench_reconfigure",   # ftc bench reconfigure
    "ftc_service.harness.bench_restart",  # ftc bench restart
    "ftc_service.harness.bench_detect",   # ftc bench detect
    "ftc_service.harness.bench_campaign",  # ftc bench campaign
    "ftc_service.harness.bench_simulate",  # ftc bench simulate
    "ftc_service.harness.bench_arm_loss",  # ftc bench arm-loss
    "ftc_service.harness.bench_standin",   # ftc bench standin
    "ftc_service.harness.bench_holdout",   # ftc bench holdout
)


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    parser = subparsers.add_parser(
        "bench", help="benchmark figures as JSON (allocation, plant, flood, loop, fuzz, reconfigure, restart, detect, campaign, simulate, arm-loss, standin, holdout)",
        description="Run a benchmark and print its figures as one JSON document on stdout; "
        "progress goes to stderr.",
    )
    sub = parser.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for name in BENCH_MODULES:
        importlib.import_module(name).register(sub)
