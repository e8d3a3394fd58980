"""``ftc bench detect``: the detection sweep of issue 10 (close faults, stuck rotors, arming).

A sweep of short in-process flights (:func:`ftc_service.harness.simulate.run_simulation`,
1 m hover, take-off at 0.5 s, faults from 4 s, landing at 7 s), one JSON document on
stdout with a count per category (progress on stderr). The categories:

``pairs``
    Two motors ``off`` at a gap of ``--gaps`` seconds (0 = the same instant), for every
    pair whose set the offline table calls ``controllable``, observer alone (no rpm
    telemetry); for a gap above 0 both orders.
``stuck``
    One motor ``stuck`` (its rotor keeps its speed) without rpm telemetry, every motor,
    in hover (at 4 s) and in the climb (at 1.5 s, about 0.5 m up).
``interference``
    One motor ``off`` on ``coax_octo_interference``, observer alone, every motor, both
    ``off_mode`` values (brake, freewheel), seeds 1-3.
``climb``, ``landing``
    One motor ``off``, observer alone, every motor, when the true height is 0.15 and
    0.25 m in the climb / 0.09 and 0.05 m in the landing (times taken from a fault-free
    reference flight of the same plan).

For each run: ``survived`` (no crash), ``correct`` (every fault isolated, on the right
motor, and the final failed set is the set of faulted motors), ``wrong`` (the summary's
``wrong_isolations`` > 0), the latency of the last isolation and the largest tilt. A
stuck run counts as ``safe`` if it survived with no wrong isolation (a hold and land
without switching is a safe answer to a stuck rotor seen by the observer alone).
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import tempfile
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

__all__ = ["CATEGORIES", "controllable_pairs", "handler", "register", "run_case", "summarize_runs", "sweep_cases"]

CATEGORIES = ("pairs", "stuck", "interference", "climb", "landing")
TAKEOFF_S = 0.5
FAULT_S = 4.0
LAND_S = 7.0
DURATION_S = 10.0
CLIMB_STUCK_S = 1.5
CLIMB_HEIGHTS_M = (0.15, 0.25)
LANDING_HEIGHTS_M = (0.09, 0.05)


def _scenario_dict(name: str, faults: list[dict[str, Any]], *, airframe: str = "coax_octo_paper",
                   seed: int = 1, plant: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"name": name, "duration_s": DURATION_S, "seed": seed, "airframe": airframe,
            "flight": {"takeoff_s": TAKEOFF_S, "altitude_m": 1.0, "land_s": LAND_S},
            "faults": faults, "sitl": {"esc_telemetry_hz": 0, "noise": True, "gusts": False,
                                       "plant": dict(plant or {})}}


def controllable_pairs(airframe_name: str = "coax_octo_paper") -> list[tuple[int, int]]:
    """Motor pairs (1-based) whose failed set the offline table calls ``controllable``."""
    from mixers.airframe import load_airframe
    from mixers.table import default_table

    table = default_table(load_airframe(airframe_name))
    return [p for p in itertools.combinations(range(1, table.n_motors + 1), 2)
            if table.entry(p).status == "controllable"]


def _motor_numbers(airframe_name: str) -> range:
    """The motor numbers 1..n of an airframe."""
    from mixers.airframe import load_airframe

    return range(1, load_airframe(airframe_name).n_motors + 1)


def _reference_times() -> tuple[list[float], list[float]]:
    """Times (s) at which a fault-free flight of the plan passes the climb and landing heights."""
    import numpy as np

    from sitl.scenario import parse_scenario
    from ftc_service.harness.simulate import run_simulation
    from ftc_service.offline.summary import read_state_csv

    with tempfile.TemporaryDirectory() as tmp:
        run_simulation(parse_scenario(_scenario_dict("reference", [])), tmp)
        st = read_state_csv(Path(tmp) / "state.csv")
    t, h = st["t_s"], st["z_m"][0] - st["z_m"]
    climb = [float(t[np.nonzero((t > TAKEOFF_S) & (h >= x))[0][0]]) for x in CLIMB_HEIGHTS_M]
    landing = [float(t[np.nonzero((t > LAND_S) & (h <= x))[0][0]]) for x in LANDING_HEIGHTS_M]
    return climb, landing


def sweep_cases(categories: tuple[str, ...], gaps: tuple[float, ...], seeds: tuple[int, ...] = (1, 2, 3)
                ) -> Iterator[dict[str, Any]]:
    """The cases of the sweep: ``{"category", "label", "scenario"}`` (a scenario dict)."""
    def off(t: float, m: int) -> dict[str, Any]:
        return {"t_s": round(t, 4), "motor": m, "type": "off"}

    if "pairs" in categories:
        for a, b in controllable_pairs():
            for gap in gaps:
                for first, second in ([(a, b)] if gap == 0 else [(a, b), (b, a)]):
                    faults = [off(FAULT_S, first), off(FAULT_S + gap, second)]
                    yield {"category": "pairs", "label": f"{first},{second} gap {gap}", "gap_s": gap,
                           "scenario": _scenario_dict(f"pair-{first}-{second}-{gap}", faults)}
    if "stuck" in categories:
        for where, t in (("hover", FAULT_S), ("climb", CLIMB_STUCK_S)):
            for m in _motor_numbers("coax_octo_paper"):
                yield {"category": "stuck", "label": f"{m} {where}", "where": where,
                       "scenario": _scenario_dict(f"stuck-{m}-{where}", [{"t_s": t, "motor": m, "type": "stuck"}])}
    if "interference" in categories:
        for mode in ("brake", "freewheel"):
            for seed in seeds:
                for m in _motor_numbers("coax_octo_interference"):
                    yield {"category": "interference", "label": f"{m} {mode} seed {seed}", "off_mode": mode,
                           "scenario": _scenario_dict(f"interference-{m}-{mode}", [off(FAULT_S, m)],
                                                      airframe="coax_octo_interference", seed=seed,
                                                      plant={"off_mode": mode})}
    if "climb" in categories or "landing" in categories:
        climb, landing = _reference_times()
        for cat, times, heights in (("climb", climb, CLIMB_HEIGHTS_M), ("landing", landing, LANDING_HEIGHTS_M)):
            if cat not in categories:
                continue
            for t, h in zip(times, heights):
                for m in _motor_numbers("coax_octo_paper"):
                    yield {"category": cat, "label": f"{m} at {h} m", "height_m": h,
                           "scenario": _scenario_dict(f"{cat}-{m}-{h}", [off(t, m)])}


def run_case(case: dict[str, Any], detector: str | None = None) -> dict[str, Any]:
    """Fly one case; return its judged result (module docstring)."""
    from sitl.scenario import parse_scenario
    from ftc_service.harness.simulate import run_simulation

    sc = parse_scenario(case["scenario"])
    kwargs: dict[str, Any] = {} if detector is None else {"detector": detector}
    with tempfile.TemporaryDirectory() as tmp:
        s = run_simulation(sc, tmp, **kwargs)
    faulted = sorted({f.motor for f in sc.faults if f.type != "ok"})
    faults = s["faults"]
    correct = (all(f["correct"] for f in faults) and sorted(s["final_failed"]) == faulted)
    lat = [f["latency_s"] for f in faults if f["latency_s"] is not None]
    t_last_fault = max(f.t_s for f in sc.faults)
    t_last_iso = max((f["isolated_s"] for f in faults if f["isolated_s"] is not None), default=None)
    out = {k: v for k, v in case.items() if k != "scenario"}
    out.update(survived=bool(s["survived"]), correct=bool(correct), wrong=int(s["wrong_isolations"]),
               false_alarms=int(s["false_alarms"]), final_failed=s["final_failed"],
               latencies_s=lat, max_tilt_deg=s["max_tilt_deg"], landed=bool(s["landed"]),
               crash_reason=s["crash_reason"],
               set_latency_s=None if t_last_iso is None or not correct else round(t_last_iso - t_last_fault, 4))
    return out


def _count(runs: list[dict[str, Any]]) -> dict[str, Any]:
    lat = [r["set_latency_s"] for r in runs if r["set_latency_s"] is not None]
    tilt = [r["max_tilt_deg"] for r in runs if r["max_tilt_deg"] is not None]
    return {"runs": len(runs), "survived": sum(r["survived"] for r in runs),
            "correct": sum(r["correct"] for r in runs),
            "wrong_isolation_runs": sum(r["wrong"] > 0 for r in runs),
            "safe": sum(r["survived"] and r["wrong"] == 0 for r in runs),
            "latency_s_median": statistics.median(lat) if lat else None,
            "latency_s_max": max(lat) if lat else None,
            "max_tilt_deg_max": max(tilt) if tilt else None}


def summarize_runs(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts per category, and per gap / place / off mode within it."""
    out: dict[str, Any] = {}
    for cat in CATEGORIES:
        rs = [r for r in runs if r["category"] == cat]
        if not rs:
            continue
        entry = {"all": _count(rs)}
        key = {"pairs": "gap_s", "stuck": "where", "interference": "off_mode",
               "climb": "height_m", "landing": "height_m"}[cat]
        for v in sorted({r[key] for r in rs}, key=str):
            entry[f"{key}={v}"] = _count([r for r in rs if r[key] == v])
        out[cat] = entry
    return out


def _run_all(cases: list[dict[str, Any]], workers: int, detector: str | None) -> list[dict[str, Any]]:
    results: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for i, r in enumerate(pool.map(run_case, cases, [detector] * len(cases))):
            results.append(r)
            flag = "ok" if r["survived"] and r["correct"] else ("survived" if r["survived"] else "CRASHED")
            print(f"bench detect: {i + 1}/{len(cases)} {r['category']} {r['label']}: {flag}"
                  f" failed={r['final_failed']} wrong={r['wrong']}", file=sys.stderr, flush=True)
    return results


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "detect", help="detection sweep: close double faults, stuck rotors without rpm, interference, arming",
        description="Fly the detection sweep in process (observer alone) and print counts per category as JSON.")
    parser.add_argument("--categories", default=",".join(CATEGORIES), metavar="LIST",
                        help="comma-separated subset of " + ", ".join(CATEGORIES) + " [all]")
    parser.add_argument("--gaps", default="0,0.05,0.1,0.3", metavar="LIST",
                        help="gaps (s) between the two faults of a pair [%(default)s]")
    parser.add_argument("--workers", type=int, default=2, help="processes flying cases at once [%(default)s]")
    parser.add_argument("--detector", default=None, help="detector name for run_simulation (default: its own)")
    parser.add_argument("--runs", action="store_true", help="include every run's result in the JSON")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    cats = tuple(c.strip() for c in args.categories.split(",") if c.strip())
    bad = [c for c in cats if c not in CATEGORIES]
    if bad or args.workers < 1:
        print(f"ftc bench detect: unknown categories {bad}" if bad else "--workers must be >= 1", file=sys.stderr)
        return 2
    gaps = tuple(float(g) for g in args.gaps.split(","))
    cases = list(sweep_cases(cats, gaps))
    runs = _run_all(cases, args.workers, args.detector)
    doc: dict[str, Any] = {"categories": summarize_runs(runs)}
    doc["failures"] = [f"{r['category']} {r['label']}: survived={r['survived']} failed={r['final_failed']} "
                       f"wrong={r['wrong']}" for r in runs if not (r["survived"] and r["correct"])]
    if args.runs:
        doc["runs"] = runs
    print(json.dumps(doc, indent=1))
    return 0
