"""``ftc bench campaign``: campaign throughput, 1 vs 2 workers and local pool vs Dask, in one run.

A subset of a campaign's flights (``--flights N`` of the spec's list, evenly spaced so
that every detector, rpm rate and sequence size is in it) is flown three times into
temporary directories: on the local pool with 1 worker, on the local pool with
``--workers`` (default 2) and on a Dask LocalCluster with as many workers. Each run's
wall time counts from the start of the pool or cluster to the last result (start-up
included). Printed as one JSON document: flights per minute of each run, the ratios
``pool_n_vs_1`` and ``dask_vs_pool`` (each pair measured in the same bench run, so on
the same machine load), whether the three runs gave identical sorted results (wall
clock fields aside), and the estimated duration of the whole campaign on the pool
with ``--workers`` workers (its flights / the measured rate). Each run also reports the
CPU seconds its processes used (this process and the waited-for workers) and per
flight; ``estimated_full_campaign_min_one_core_per_worker`` is the whole campaign at
the 1-worker run's CPU seconds per flight, each worker with a core of its own: the
figure for a quiet machine when this one is shared. ``steady_flights_per_min`` counts
from the moment every worker delivered its first flight to the last result (start-up
excluded, as it is amortised over a whole campaign), with the ``_steady`` ratios.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["bench_campaign", "register"]


def _strip(lines: list[dict[str, Any]]) -> list[dict[str, Any]]:
    from ftc_service.harness.campaign import WALL_CLOCK_FIELDS

    return [{k: v for k, v in r.items() if k not in WALL_CLOCK_FIELDS} for r in lines]


def _steady(arrivals: list[float], workers: int) -> float | None:
    """Flights per minute between the first and the last result once every worker delivered
    one (start-up excluded: what a campaign of 1,700 flights sees)."""
    if len(arrivals) <= workers + 1:
        return None
    span = arrivals[-1] - arrivals[workers - 1]
    return round(60.0 * (len(arrivals) - workers) / span, 2) if span > 0 else None


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and of its waited-for descendants (the workers)."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def bench_campaign(spec_name: str = "compare", n_flights: int = 40, workers: int = 2,
                   executors: tuple[str, ...] = ("pool_1", "pool_n", "dask_n")) -> dict[str, Any]:
    """Run the measurement of the module docstring and return its document."""
    from ftc_service.offline.campaign_results import read_results
    from ftc_service.offline.campaign_spec import load_spec
    from ftc_service.harness.campaign import RESULTS_FILE, plan_campaign, run_campaign

    spec = load_spec(spec_name)
    flights, _ = plan_campaign(spec)
    n = max(1, min(n_flights, len(flights)))
    step = len(flights) / n
    subset = [flights[int(i * step)] for i in range(n)]
    runs: dict[str, Any] = {}
    results: dict[str, list[dict[str, Any]]] = {}
    with tempfile.TemporaryDirectory(prefix="ftc-bench-campaign-") as tmp:
        for name in executors:
            w = 1 if name == "pool_1" else workers
            dask = "local" if name.startswith("dask") else None
            out = Path(tmp) / name
            print(f"ftc bench campaign: {name}: {n} flights, {w} worker(s)", file=sys.stderr, flush=True)
            arrivals: list[float] = []
            cpu0 = _cpu_s()
            t0 = time.perf_counter()
            run_campaign(spec, out, workers=w, dask=dask, report=False, flights=subset, progress=False,
                         log=lambda line: None, on_result=lambda line: arrivals.append(time.perf_counter()))
            wall = time.perf_counter() - t0
            cpu = _cpu_s() - cpu0
            runs[name] = {"workers": w, "executor": "dask-local" if dask else "pool", "wall_s": round(wall, 2),
                          "flights_per_min": round(60.0 * n / wall, 2), "cpu_s": round(cpu, 2),
                          "cpu_s_per_flight": round(cpu / n, 3),
                          "steady_flights_per_min": _steady(arrivals, w)}
            results[name] = _strip(read_results(out / RESULTS_FILE)[0])
    doc: dict[str, Any] = {"spec": spec.name, "flights_total": len(flights), "flights_measured": n,
                           "workers": workers, "runs": runs}
    if "pool_1" in runs and "pool_n" in runs:
        doc["pool_n_vs_1"] = round(runs["pool_n"]["flights_per_min"] / runs["pool_1"]["flights_per_min"], 3)
    if "pool_n" in runs and "dask_n" in runs:
        doc["dask_vs_pool"] = round(runs["dask_n"]["flights_per_min"] / runs["pool_n"]["flights_per_min"], 3)
        a, b = runs["dask_n"]["steady_flights_per_min"], runs["pool_n"]["steady_flights_per_min"]
        doc["dask_vs_pool_steady"] = round(a / b, 3) if a and b else None
    if "pool_1" in runs and "pool_n" in runs:
        a, b = runs["pool_n"]["steady_flights_per_min"], runs["pool_1"]["steady_flights_per_min"]
        doc["pool_n_vs_1_steady"] = round(a / b, 3) if a and b else None
    names = list(results)
    doc["identical_results"] = all(results[k] == results[names[0]] for k in names[1:])
    ref = runs.get("pool_n") or next(iter(runs.values()))
    doc["estimated_full_campaign_min"] = round(len(flights) / ref["flights_per_min"], 1)
    # what the machine's other load does not inflate much: the CPU seconds a flight took
    cpu_flight = runs.get("pool_1", ref)["cpu_s_per_flight"]
    doc["estimated_full_campaign_min_one_core_per_worker"] = round(len(flights) * cpu_flight / workers / 60.0, 1)
    doc["note"] = ("wall time per run includes starting the pool or cluster; the machine's other load is not "
                   "controlled here: compare the ratios of one bench run")
    return doc


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "campaign", help="campaign throughput: 1 vs N workers, local pool vs Dask LocalCluster",
        description="Fly a subset of a campaign on the local pool with 1 and with N workers and on a Dask "
        "LocalCluster with N workers, in one run; print flights per minute, the ratios, whether the results "
        "were identical, and the estimated duration of the whole campaign.")
    parser.add_argument("--spec", default="compare", metavar="FILE|NAME", help="campaign spec [%(default)s]")
    parser.add_argument("--flights", type=int, default=40, metavar="N",
                        help="flights per run, evenly spaced over the spec's list [%(default)s]")
    parser.add_argument("--workers", type=int, default=2, metavar="N", help="workers of the parallel runs [2]")
    parser.add_argument("--no-dask", action="store_true", help="skip the Dask run")
    parser.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    from ftc_service.offline.campaign_spec import CampaignError

    if args.flights < 1 or args.workers < 1:
        print("ftc bench campaign: --flights and --workers must be at least 1", file=sys.stderr)
        return 2
    executors = ("pool_1", "pool_n") if args.no_dask else ("pool_1", "pool_n", "dask_n")
    try:
        doc = bench_campaign(args.spec, args.flights, args.workers, executors)
    except CampaignError as err:
        print(f"ftc bench campaign: {err}", file=sys.stderr)
        return 2
    print(json.dumps(doc, indent=2))
    return 0
