"""Sweep: a whole coaxial arm lost at 20 m (both orders of its two rotors), seeds 1-3, with and without rpm.

Not a test (pytest does not collect it): run ``python tests/sweep_arm_loss.py [AIRFRAME]``; it prints one
line per flight and a summary (JSON with ``--json``). Touchdown target: at most 1.5 m/s.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from ftc_service.harness.simulate import run_simulation
from ftc_service.offline.summary import read_state_csv
from sitl.scenario import parse_scenario

ARMS = [(1, 2), (2, 1), (3, 4), (4, 3), (5, 6), (6, 5), (7, 8), (8, 7)]


def fly(airframe: str, first: int, second: int, seed: int, esc_hz: float, out: Path) -> dict:
    sc = parse_scenario({
        "name": f"arm-{first}-{second}", "duration_s": 60.0, "seed": seed, "airframe": airframe,
        "flight": {"takeoff_s": 1.0, "altitude_m": 20.0, "land_s": 59.0},
        "faults": [{"t_s": 16.0, "motor": first, "type": "off"}, {"t_s": 19.0, "motor": second, "type": "off"}],
        "sitl": {"esc_telemetry_hz": esc_hz}})
    s = run_simulation(sc, out)
    st = read_state_csv(out / "state.csv")
    i = int(np.searchsorted(st["t_s"], 19.0))
    td = s["touchdown_ned_m"]
    drift = None if td is None else float(np.hypot(td[0] - st["x_m"][i], td[1] - st["y_m"][i]))
    return {"airframe": airframe, "faults": [first, second], "seed": seed, "esc_hz": esc_hz,
            "outcome": s["outcome"], "touchdown_speed_m_s": s["touchdown_speed_m_s"], "drift_m": drift,
            "correct": all(f["correct"] for f in s["faults"]), "max_tilt_deg": s["max_tilt_deg"]}


def main() -> int:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    airframe = args[0] if args else "coax_octo_paper"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for first, second in ARMS:
            for esc_hz in (100.0, 0.0):
                for seed in (1, 2, 3):
                    r = fly(airframe, first, second, seed, esc_hz, Path(tmp) / f"{first}{second}{seed}{esc_hz:.0f}")
                    rows.append(r)
                    if "--json" not in sys.argv:
                        print(json.dumps(r), flush=True)
    ok = [r for r in rows if r["outcome"] == "landed" and r["touchdown_speed_m_s"] <= 1.5]
    speeds = [r["touchdown_speed_m_s"] for r in rows if r["touchdown_speed_m_s"] is not None]
    summary = {"airframe": airframe, "flights": len(rows), "landed_at_most_1.5_m_s": len(ok),
               "touchdown_speed_max_m_s": max(speeds) if speeds else None,
               "touchdown_speed_median_m_s": float(np.median(speeds)) if speeds else None,
               "drift_max_m": max((r["drift_m"] for r in rows if r["drift_m"] is not None), default=None)}
    print(json.dumps(summary if "--json" not in sys.argv else {"summary": summary, "flights": rows}))
    return 0 if len(ok) == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
