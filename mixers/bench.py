"""``ftc bench allocation``: time per allocation call of every allocator, side by side.

For the nominal set and the paper's flight sequence {6}, {2,6}, {2,4,6}, {2,4,6,8}
(one to four failures), draws random wrenches near hover and calls every allocator on
the same wrenches in ten interleaved rounds (so slow drifts of the machine hit all
alike), timing each call with ``time.perf_counter_ns``. Prints one JSON document on stdout: per allocator and
set the median and 99th percentile in microseconds and the largest wrench error, the
qp/table ratio of medians, and the time to build the whole table. Progress on stderr.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    import numpy as np

    from mixers.airframe import Airframe
    from mixers.table import MixerTable

__all__ = ["register", "run"]

ROUNDS = 10

#: The paper's flight: motors 6, 2, 4, 8 fail in turn (section IV).
BENCH_SETS = ((), (6,), (2, 6), (2, 4, 6), (2, 4, 6, 8))


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = subparsers.add_parser(
        "allocation", help="time per allocation call of each allocator and QP solver",
        description="Median and p99 time per allocate() call for the table, qp (each "
        "solver), best_effort and paper allocators over random wrenches near hover, for "
        "0 to 4 failed motors, and the time to build the whole table. JSON on stdout.",
    )
    p.add_argument("--calls", type=int, default=2000, metavar="N",
                   help="calls per allocator and fault set (default 2000)")
    p.add_argument("--seed", type=int, default=1, metavar="S", help="random seed (default 1)")
    p.add_argument("--airframe", default="coax_octo_paper", metavar="NAME|FILE",
                   help="airframe (default coax_octo_paper)")
    p.add_argument("--spread", type=float, default=1.0, metavar="X",
                   help="scale of the random wrench deviations from hover (default 1: thrust "
                   "sd 5 %% of m g, moments sd 0.1 F on each scaled axis); larger values "
                   "make more requests unattainable and exercise the saturation branch")
    p.set_defaults(func=_cmd)


def _stats(ns: list[int]) -> dict[str, float]:
    import numpy as np

    a = np.asarray(ns, dtype=float) / 1e3
    return {"median_us": round(float(np.median(a)), 3),
            "p99_us": round(float(np.percentile(a, 99)), 3)}


def run(airframe_name: str = "coax_octo_paper", calls: int = 2000, seed: int = 1,
        spread: float = 1.0, progress: TextIO | None = None) -> dict[str, Any]:
    """Run the benchmark and return the JSON document as a dict."""
    import numpy as np

    from mixers.airframe import load_airframe
    from mixers.qp import DEFAULT_SOLVER, SOLVERS

    def say(msg: str) -> None:
        if progress is not None:
            print(msg, file=progress, flush=True)

    af = load_airframe(airframe_name)
    table, first, builds = _build_table_timed(af, say)

    rng = np.random.default_rng(seed)
    names = ["table", *(f"qp[{s}]" for s in SOLVERS), "best_effort", "paper"]
    results: dict[str, dict[str, dict[str, float]]] = {n: {} for n in names}
    saturated: dict[str, float] = {}
    all_ns: dict[str, list[int]] = {n: [] for n in names}
    for fs in BENCH_SETS:
        label = str(len(fs))
        ns, err, saturated[label] = _bench_fault_set(af, fs, table, rng, calls, spread, say)
        for n in ns:
            results[n][label] = {**_stats(ns[n]), "max_wrench_error_n": float(f"{err[n]:.3g}")}
            all_ns[n].extend(ns[n])
    for n in names:
        results[n]["all"] = _stats(all_ns[n])
    qp_name = f"qp[{DEFAULT_SOLVER}]"
    ratio = {k: round(results[qp_name][k]["median_us"] / results["table"][k]["median_us"], 2)
             for k in results["table"]}
    return {
        "benchmark": "allocation",
        "airframe": af.name,
        "calls": calls,
        "seed": seed,
        "spread": spread,
        "fault_sets": {str(len(fs)): list(fs) for fs in BENCH_SETS},
        "unattainable_fraction": saturated,
        "allocators": results,
        "qp_default_solver": DEFAULT_SOLVER,
        "qp_table_ratio": ratio,
        "table_build_s": round(float(np.median(builds)), 3),
        "table_build_first_s": round(first, 3),
        "table_fault_sets": len(table),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "notes": "max_wrench_error_n: largest |B T - v| / [1, L, L, Kt/(Kf S)] over the calls, "
                 "including requests outside the attainable set (unattainable_fraction); "
                 "paper is the literal scaling of the paper and is not exact away from hover",
    }


def _build_table_timed(af: Airframe, say: Callable[[str], None]) -> tuple[MixerTable, float, list[float]]:
    """The table of ``af``, the time of its first build (s) and of two more builds."""
    from mixers.table import build_table

    say("building the table (3 times) ...")
    t0 = time.perf_counter()
    table = build_table(af)
    first = time.perf_counter() - t0
    builds = []
    for _ in range(2):
        t0 = time.perf_counter()
        build_table(af)
        builds.append(time.perf_counter() - t0)
    return table, first, builds


def _bench_fault_set(af: Airframe, fs: tuple[int, ...], table: MixerTable, rng: np.random.Generator, calls: int,
                     spread: float, say: Callable[[str], None]) -> tuple[dict[str, list[int]], dict[str, float], float]:
    """Every allocator on ``calls`` random wrenches near hover with ``fs`` failed: the time of each
    call (ns) and the largest wrench error per allocator, and the fraction of unattainable wrenches."""
    import numpy as np

    from mixers.allocators import make_allocator
    from mixers.problem import AllocationProblem
    from mixers.qp import SOLVERS, QPSolver

    p = AllocationProblem.of(af, fs)
    allocs = {"table": make_allocator("table", af, fs, table=table)}
    for s in SOLVERS:
        allocs[f"qp[{s}]"] = make_allocator("qp", af, fs, table=table, solver=s)
    allocs["best_effort"] = make_allocator("best_effort", af, fs, table=table)
    allocs["paper"] = make_allocator("paper", af, fs, table=table)
    # near hover: thrust +-5 %, moments ~0.1 rotor hover thrust on each scaled axis
    wrenches = p.hover + spread * rng.normal(0.0, 1.0, (calls, 4)) * p.scale * np.array(
        [0.05 * af.weight_n, 0.1 * af.hover_thrust_n, 0.1 * af.hover_thrust_n,
         0.1 * af.hover_thrust_n])
    say(f"fault set {list(fs) or 'none'}: {calls} calls x {len(allocs)} allocators ...")
    ns: dict[str, list[int]] = {n: [] for n in allocs}
    err = dict.fromkeys(allocs, 0.0)
    clock = time.perf_counter_ns
    # ROUNDS rounds; in each, every allocator runs its block of the same wrenches
    for block in np.array_split(wrenches, ROUNDS):
        for n, a in allocs.items():
            out = []
            times = ns[n]
            for w in block:
                t0 = clock()
                c = a.allocate(w)
                times.append(clock() - t0)
                out.append(c)
            achieved = (np.array(out) * af.max_thrust_n) @ p.B.T
            err[n] = max(err[n], float(np.max(np.abs(achieved - block) / p.scale)))
    exact = QPSolver(p.B, p.lo, p.hi, p.scale, "quadprog")
    attainable = [exact.min_energy(w) is not None for w in wrenches]
    return ns, err, round(1.0 - float(np.mean(attainable)), 4)


def _cmd(args: argparse.Namespace) -> int:
    from mixers.errors import MixersError

    if args.calls < 10:
        print("ftc bench allocation: --calls must be at least 10", file=sys.stderr)
        return 2
    try:
        doc = run(args.airframe, args.calls, args.seed, args.spread, progress=sys.stderr)
    except MixersError as err:
        print(f"ftc bench allocation: {err}", file=sys.stderr)
        return 2
    print(json.dumps(doc, indent=1))
    return 0
