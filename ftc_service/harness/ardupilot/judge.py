"""The verdict on one ArduPilot flight, from the plant's truth and the daemon's events.

Peak tilt and altitude loss per failure come from ``state.csv`` (``offline.fault_windows``);
isolations and their latency from the daemon's ``events.jsonl`` matched to the truth's
``fault_injected`` records (``offline.summary.match_faults``); the outcome from the truth's
``crash`` and ``touchdown`` records. Nothing the autopilot or the daemon says about
itself decides a verdict.

The daemon stamps its events with ArduPilot's clock, the truth with the plant's; in the
runs measured they differ by 10-20 ms (ArduPilot's behind; docs/ardupilot.md), so the
isolation latency from the events is a lower bound. ``mixer_effect_s`` (failure to the
failed motor's output at no thrust) is measured on the plant's clock alone.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ftc_service.offline.fault_windows import fault_windows
from ftc_service.offline.summary import match_faults, read_state_csv

__all__ = ["judge", "read_jsonl"]


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The records of a JSON-lines file ([] if it does not exist; a torn last line is skipped)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def _mixer_effect_s(truth: list[dict[str, Any]], motor: int, injected_s: float) -> float | None:
    """Plant seconds from a failure to the moment ArduPilot's output of that motor dropped to
    no thrust (the physics' ``motor_output_idle`` record): isolation, request, the script's
    load and ArduPilot's next output, all on the plant's clock. None: it never did."""
    drops = [float(r["t_s"]) for r in truth if r.get("kind") == "motor_output_idle"
             and r.get("motor") == motor and float(r["t_s"]) >= injected_s]
    return round(min(drops) - injected_s, 4) if drops else None


def judge(run_dir: Path, *, spec_dict: Mapping[str, Any], error: str | None,
          exit_codes: Mapping[str, int], hold_s: float) -> dict[str, Any]:
    """The flight's summary (written by the caller as ``summary.json``); the last failure's
    window ends ``hold_s`` after it (the landing follows), or at a crash."""
    truth = read_jsonl(run_dir / "physics" / "truth.jsonl")
    events = read_jsonl(run_dir / "daemon" / "events.jsonl")
    state_path = run_dir / "physics" / "state.csv"
    injected = [(float(r["t_s"]), int(r["motor"])) for r in truth
                if r.get("kind") == "fault_injected" and r.get("type") != "ok"]
    crash = next((r for r in truth if r.get("kind") == "crash"), None)
    windows = []
    if state_path.exists() and injected:
        end = min(injected[-1][0] + hold_s, float(crash["t_s"]) if crash else float("inf"))
        windows = [w.to_dict() for w in fault_windows(read_state_csv(state_path), injected, end)]
    faults, false_alarms, wrong = match_faults(truth, events)
    for f in faults:
        f["mixer_effect_s"] = _mixer_effect_s(truth, f["motor"], f["injected_s"])
    switched = [e for e in events if e.get("kind") == "mixer_switched"]
    return {
        "spec": dict(spec_dict),
        "outcome": "crashed" if crash else ("aborted" if error else "landed"),
        "error": error,
        "crash": crash,
        "windows": windows,
        "faults": faults,
        "false_alarms": false_alarms,
        "wrong_isolations": wrong,
        "mixer_switches": [{k: e.get(k) for k in ("t_s", "mask", "attempts", "confirm_latency_s")}
                           for e in switched],
        "exit_codes": dict(exit_codes),
    }
