"""``ftc bench arm-loss``: a whole coaxial arm lost in hover at 20 m.

Both rotors of one arm fail 3 s apart (both orders of each of the four arms), seeds 1-3,
with ESC rpm at 100 Hz and without it (observer alone): 48 flights per airframe, flown
in process (:func:`ftc_service.harness.simulate.run_simulation`) by a process pool. A
flight passes when it lands at no more than 1.5 m/s. Prints one JSON document: the
summary (and every flight with ``--runs``); progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["TOUCHDOWN_LIMIT_M_S", "arm_loss_cases", "arm_orders", "fly_arm_loss", "register", "summarize"]

#: the landing a flight must make to pass
TOUCHDOWN_LIMIT_M_S = 1.5


def arm_orders(airframe: str) -> tuple[tuple[int, int], ...]:
    """(first, second) failed rotor of each coaxial arm of ``airframe`` (its partners), both orders."""
    from mixers.airframe import load_airframe

    partners = load_airframe(airframe).partners
    return tuple((m, partners[m]) for m in sorted(partners))


def arm_loss_cases(airframe: str, seeds: tuple[int, ...] = (1, 2, 3),
                   esc_hz: tuple[float, ...] = (100.0, 0.0)) -> list[dict[str, Any]]:
    """Every (arm order, rpm rate, seed) of the sweep as keyword arguments of :func:`fly_arm_loss`."""
    return [{"airframe": airframe, "first": first, "second": second, "seed": seed, "esc_hz": hz}
            for first, second in arm_orders(airframe) for hz in esc_hz for seed in seeds]


def fly_arm_loss(airframe: str, first: int, second: int, seed: int, esc_hz: float) -> dict[str, Any]:
    """Fly one arm loss (faults at 16 s and 19 s, landing from 59 s) and say how it ended."""
    from ftc_service.harness.simulate import run_simulation
    from ftc_service.offline.summary import read_state_csv
    from sitl.scenario import parse_scenario

    sc = parse_scenario({
        "name": f"arm-{first}-{second}", "duration_s": 60.0, "seed": seed, "airframe": airframe,
        "flight": {"takeoff_s": 1.0, "altitude_m": 20.0, "land_s": 59.0},
        "faults": [{"t_s": 16.0, "motor": first, "type": "off"}, {"t_s": 19.0, "motor": second, "type": "off"}],
        "sitl": {"esc_telemetry_hz": esc_hz}})
    with tempfile.TemporaryDirectory() as tmp:
        s = run_simulation(sc, Path(tmp))
        st = read_state_csv(Path(tmp) / "state.csv")
    i = int(np.searchsorted(st["t_s"], 19.0))
    td = s["touchdown_ned_m"]
    drift = None if td is None else float(np.hypot(td[0] - st["x_m"][i], td[1] - st["y_m"][i]))
    return {"airframe": airframe, "faults": [first, second], "seed": seed, "esc_hz": esc_hz,
            "outcome": s["outcome"], "touchdown_speed_m_s": s["touchdown_speed_m_s"], "drift_m": drift,
            "correct": all(f["correct"] for f in s["faults"]), "max_tilt_deg": s["max_tilt_deg"]}


def _passed(r: dict[str, Any]) -> bool:
    speed = r["touchdown_speed_m_s"]
    return bool(r["outcome"] == "landed" and speed is not None and speed <= TOUCHDOWN_LIMIT_M_S)


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts and extremes over the flights of the sweep."""
    speeds = [r["touchdown_speed_m_s"] for r in rows if r["touchdown_speed_m_s"] is not None]
    drifts = [r["drift_m"] for r in rows if r["drift_m"] is not None]
    return {"flights": len(rows), "landed_at_most_1.5_m_s": sum(_passed(r) for r in rows),
            "isolations_correct": sum(bool(r["correct"]) for r in rows),
            "touchdown_speed_min_m_s": min(speeds, default=None),
            "touchdown_speed_max_m_s": max(speeds, default=None),
            "touchdown_speed_median_m_s": float(np.median(speeds)) if speeds else None,
            "drift_max_m": max(drifts, default=None),
            "failures": [f"arm {r['faults']} seed {r['seed']} esc {r['esc_hz']:g} Hz: {r['outcome']} "
                         f"at {r['touchdown_speed_m_s']} m/s" for r in rows if not _passed(r)]}


def _fly_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    return fly_arm_loss(**kwargs)


def _handler(args: argparse.Namespace) -> int:
    if args.workers < 1:
        print("ftc bench arm-loss: --workers must be >= 1", file=sys.stderr)
        return 2
    cases = arm_loss_cases(args.airframe)
    rows: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for i, r in enumerate(pool.map(_fly_kwargs, cases)):
            rows.append(r)
            print(f"bench arm-loss: {i + 1}/{len(cases)} arm {r['faults']} seed {r['seed']} "
                  f"esc {r['esc_hz']:g} Hz: {r['outcome']} {r['touchdown_speed_m_s']} m/s",
                  file=sys.stderr, flush=True)
    doc: dict[str, Any] = {"airframe": args.airframe, "summary": summarize(rows)}
    if args.runs:
        doc["runs"] = rows
    print(json.dumps(doc, indent=1))
    return 0 if doc["summary"]["landed_at_most_1.5_m_s"] == len(rows) else 1


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "arm-loss", help="a whole coaxial arm lost at 20 m: 8 orders x seeds 1-3 x rpm on/off",
        description="Fly the arm-loss sweep in process and print the landings as JSON "
                    "(exit code 1 if a flight does not land at <= 1.5 m/s).")
    parser.add_argument("--airframe", default="coax_octo_paper",
                        help="airframe name (mixers/airframes) [%(default)s]")
    parser.add_argument("--workers", type=int, default=2, help="processes flying at once [%(default)s]")
    parser.add_argument("--runs", action="store_true", help="include every flight in the JSON")
    parser.set_defaults(func=_handler)
