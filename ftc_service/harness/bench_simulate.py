"""``ftc bench simulate``: how fast ``ftc simulate`` flies a scenario, beside another checkout.

Each flight runs in a fresh Python process that imports the code of one source tree
(``PYTHONPATH`` set to it), flies the scenario once to warm up (imports, the plant's
compiled kernels, the mixer table) and then ``--flights`` more times, timing each
``run_simulation`` call with ``time.perf_counter`` (files written to a temporary
directory, as ``ftc simulate`` writes them). With ``--against DIR`` (the root of another
checkout, e.g. ``git worktree add /tmp/before 13477db``) the two trees take turns round
after round, so both see the same machine load; the document gives each tree's median
wall time and real-time factor (simulated seconds per wall second), the ratio of the
medians and the median of the per-round ratios, and whether the two flew to the same
isolations (the summary's fault list and survival).
"""

from __future__ import annotations

__all__ = ["bench_simulate", "register"]

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

# run in the child: prints one JSON line of the timed flights
_CHILD = r"""
import json, sys, tempfile, time
import ftc_service
from ftc_service.harness.simulate import run_simulation
name, n = sys.argv[1], int(sys.argv[2])
walls = []
with tempfile.TemporaryDirectory(prefix="ftc-bench-simulate-") as d:
    s = run_simulation(name, d)
    for _ in range(n):
        t0 = time.perf_counter()
        s = run_simulation(name, d)
        walls.append(time.perf_counter() - t0)
faults = [[f.get("motor"), f.get("isolated_motor"), f.get("isolated_s")] for f in s.get("faults", [])]
print(json.dumps({"walls_s": walls, "sim_s": s.get("sim_time_s", s.get("duration_s")),
                  "survived": s.get("survived"), "faults": faults, "module": ftc_service.__file__}))
"""


def _source_root() -> Path:
    import ftc_service

    return Path(ftc_service.__file__).resolve().parent.parent


def _fly(root: Path, scenario: str, flights: int) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    proc = subprocess.run([sys.executable, "-c", _CHILD, scenario, str(flights)], env=env, cwd=str(root),
                          capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"{root}: the flight failed: {tail[0]}")
    doc: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    module = Path(doc["module"]).resolve()
    if root.resolve() not in module.parents:
        raise RuntimeError(f"{root}: the child imported {module}, not this tree (is it a checkout's root?)")
    return doc


def _summary(walls: list[float], sim_s: float) -> dict[str, Any]:
    med = statistics.median(walls)
    return {"flights": len(walls), "median_wall_s": round(med, 3), "min_wall_s": round(min(walls), 3),
            "max_wall_s": round(max(walls), 3), "realtime_factor": round(sim_s / med, 1), "sim_s": sim_s}


def bench_simulate(scenario: str = "paper-iros2015", rounds: int = 3, flights: int = 1,
                   against: Path | None = None) -> dict[str, Any]:
    """Run the measurement of the module docstring and return its document."""
    trees = {"this": _source_root()}
    if against is not None:
        trees["against"] = against.resolve()
    walls: dict[str, list[float]] = {k: [] for k in trees}
    outcome: dict[str, Any] = {}
    sim_s = 0.0
    per_round: list[float] = []
    for i in range(rounds):
        order = list(trees) if i % 2 == 0 else list(reversed(trees))
        this_round: dict[str, float] = {}
        for name in order:
            print(f"ftc bench simulate: round {i + 1}/{rounds}: {name} ({trees[name]})", file=sys.stderr, flush=True)
            doc = _fly(trees[name], scenario, flights)
            walls[name] += doc["walls_s"]
            this_round[name] = statistics.median(doc["walls_s"])
            sim_s = float(doc["sim_s"])
            outcome[name] = {"survived": doc["survived"], "faults": doc["faults"]}
        if "against" in this_round:
            per_round.append(this_round["against"] / this_round["this"])
    result: dict[str, Any] = {"scenario": scenario, "rounds": rounds, "flights_per_round": flights,
                              "trees": {k: str(v) for k, v in trees.items()},
                              **{k: _summary(v, sim_s) for k, v in walls.items()}}
    if against is not None:
        result["speedup_vs_against"] = round(statistics.median(walls["against"]) / statistics.median(walls["this"]), 3)
        result["speedup_per_round_median"] = round(statistics.median(per_round), 3)
        result["same_isolations"] = outcome["this"] == outcome["against"]
    result["note"] = "each tree in its own process after one warm-up flight; medians; compare only within one run"
    return result


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate", help="ftc simulate's speed (real-time factor), optionally beside another checkout",
        description="Time run_simulation on a scenario in fresh processes after a warm-up flight; with "
        "--against, alternate with another source tree round by round and give the speed-up.")
    parser.add_argument("--scenario", default="paper-iros2015", metavar="FILE|NAME",
                        help="shipped scenario name or TOML file [%(default)s]")
    parser.add_argument("--rounds", type=int, default=3, metavar="N", help="rounds (a process per tree each) [3]")
    parser.add_argument("--flights", type=int, default=1, metavar="N", help="timed flights per process [1]")
    parser.add_argument("--against", type=Path, metavar="DIR",
                        help="root of another checkout to compare with (e.g. from git worktree add)")
    parser.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    if args.rounds < 1 or args.flights < 1:
        print("ftc bench simulate: --rounds and --flights must be at least 1", file=sys.stderr)
        return 2
    if args.against is not None and not (args.against / "ftc_service" / "__init__.py").is_file():
        print(f"ftc bench simulate: --against {args.against}: not a checkout root (no ftc_service/ in it)",
              file=sys.stderr)
        return 2
    scenario = str(Path(args.scenario).resolve()) if Path(args.scenario).is_file() else args.scenario
    try:
        doc = bench_simulate(scenario, args.rounds, args.flights, args.against)
    except (RuntimeError, subprocess.TimeoutExpired) as err:
        print(f"ftc bench simulate: {err}", file=sys.stderr)
        return 1
    print(json.dumps(doc, indent=2))
    return 0
