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

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ftc_service.offline.fault_windows import fault_windows
from ftc_service.offline.summary import match_faults, read_jsonl, read_state_csv

__all__ = ["MIXER_EFFECT_WITHIN_S", "clock_offset_s", "judge"]

#: a failed motor's output dropping later than this after the failure is not the switch
#: (ArduPilot alone never zeroes it; every output drops at the disarm after landing)
MIXER_EFFECT_WITHIN_S = 2.0


def _servo_idle_times_s(tlog: Path, ardupilot_motor: int, idle_us: float) -> list[float]:
    """ArduPilot times (s) at which SERVO_OUTPUT_RAW shows ``ardupilot_motor`` newly at no thrust."""
    from pymavlink import mavutil

    link = mavutil.mavlink_connection(str(tlog))
    times, was_idle = [], True
    while (msg := link.recv_match(type="SERVO_OUTPUT_RAW")) is not None:
        idle = 0 < getattr(msg, f"servo{ardupilot_motor}_raw") <= idle_us
        if idle and not was_idle:
            times.append(msg.time_usec * 1e-6)
        was_idle = idle
    return times


def clock_offset_s(run_dir: Path, truth: list[dict[str, Any]]) -> float | None:
    """ArduPilot's clock minus the plant's (s), from the moments a motor's output dropped to no
    thrust: the physics' ``motor_output_idle`` record (plant time) against the first
    SERVO_OUTPUT_RAW showing it in the daemon's tlog (ArduPilot time, sent at most one
    servo interval, 5 ms, later). None without both."""
    tlog = run_dir / "daemon" / "flight.tlog"
    drops = [r for r in truth if r.get("kind") == "motor_output_idle"]
    if not tlog.exists() or not drops:
        return None
    from mixers.ardupilot.curve import ThrustCurve

    idle_us = float(ThrustCurve().pwm_from_thrust(0.0)) + 0.5
    diffs = []
    for r in drops:
        later = [t for t in _servo_idle_times_s(tlog, int(r["ardupilot_motor"]), idle_us)
                 if abs(t - float(r["t_s"])) < 0.5]
        if later:
            diffs.append(min(later, key=lambda t: abs(t - float(r["t_s"]))) - float(r["t_s"]))
    return round(sorted(diffs)[len(diffs) // 2], 4) if diffs else None


def _mixer_effect_s(truth: list[dict[str, Any]], motor: int, injected_s: float) -> float | None:
    """Plant seconds from a failure to the moment ArduPilot's output of that motor dropped to
    no thrust (the physics' ``motor_output_idle`` record): isolation, request, the script's
    load and ArduPilot's next output, all on the plant's clock. None: it never did."""
    drops = [float(r["t_s"]) for r in truth if r.get("kind") == "motor_output_idle"
             and r.get("motor") == motor and injected_s <= float(r["t_s"]) <= injected_s + MIXER_EFFECT_WITHIN_S]
    return round(min(drops) - injected_s, 4) if drops else None


def judge(run_dir: Path, *, spec_dict: Mapping[str, Any], error: str | None,
          exit_codes: Mapping[str, int], hold_s: float, land_vehicle_s: float | None = None) -> dict[str, Any]:
    """The flight's summary (written by the caller as ``summary.json``).

    The daemon's event times are put on the plant's clock with :func:`clock_offset_s` (when
    it can be measured); the last failure's window ends at the landing command
    (``land_vehicle_s``, ArduPilot's clock), else ``hold_s`` after the failure, or at a crash.
    """
    truth = read_jsonl(run_dir / "physics" / "truth.jsonl")
    offset = clock_offset_s(run_dir, truth)
    events = [{**e, "t_s": float(e["t_s"]) - (offset or 0.0)}
              for e in read_jsonl(run_dir / "daemon" / "events.jsonl") if "t_s" in e]
    state_path = run_dir / "physics" / "state.csv"
    injected = [(float(r["t_s"]), int(r["motor"])) for r in truth
                if r.get("kind") == "fault_injected" and r.get("type") != "ok"]
    crash = next((r for r in truth if r.get("kind") == "crash"), None)
    windows = []
    if state_path.exists() and injected:
        end = injected[-1][0] + hold_s if land_vehicle_s is None else land_vehicle_s - (offset or 0.0)
        end = min(end, float(crash["t_s"]) if crash else float("inf"))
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
        "clock_offset_s": offset,
        "windows": windows,
        "faults": faults,
        "false_alarms": false_alarms,
        "wrong_isolations": wrong,
        "mixer_switches": [{k: (round(e[k], 4) if k == "t_s" else e.get(k))
                            for k in ("t_s", "mask", "attempts", "confirm_latency_s")} for e in switched],
        "exit_codes": dict(exit_codes),
    }
