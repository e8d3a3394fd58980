"""``summary.json`` of a run, from the truth log, the service's events and the state CSV.

Used by ``ftc simulate`` and by ``ftc demo`` (which gets the same three inputs from two
processes), so both judge a run by the same rules:

* each ``fault_injected`` truth record (type other than ``ok``) is a fault; the
  service's ``fault_isolated`` events are matched to faults in time order: an
  isolation goes to the pending (injected, not yet isolated) fault on the same motor
  if there is one (correct), else to the earliest pending fault (wrong); an isolation
  with no fault pending is wrong too. ``detected_s`` is the first ``fault_detected``
  after the injection; ``latency_s`` = isolation time - injection time (``null`` if
  the fault was never isolated).
* ``false_alarms`` counts ``fault_detected`` events while no fault was pending.
* ``max_altitude_error_m`` is the largest distance of the true height from the plan
  altitude while the plan holds it: from the moment the true height first comes within
  2 cm of the plan altitude after take-off to the plan's ``land_s`` (or the end). The
  window comes from the plan and the truth only, never from the service's own reports,
  so a service that never says "hover" is still judged.
* ``max_tilt_deg`` is the largest true tilt ``acos(cos roll cos pitch)`` from take-off
  (the plan's ``takeoff_s``) to the first touchdown after it (or the end).
"""

from __future__ import annotations

__all__ = ["format_table", "match_faults", "read_state_csv", "summarize"]

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np



def _as_dict(obj: Any) -> dict[str, Any]:
    if isinstance(obj, Mapping):
        return dict(obj)
    if hasattr(obj, "model_dump"):
        return obj.model_dump()
    if hasattr(obj, "to_dict"):
        return obj.to_dict()
    raise TypeError(f"cannot read {type(obj).__name__} as a record")


def _round(x: float | None, nd: int = 4) -> float | None:
    return None if x is None else round(float(x), nd)


def read_state_csv(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a ``state.csv`` (header line of names, then numbers) as arrays."""
    path = Path(path)
    with path.open(encoding="utf-8") as fh:
        names = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if data.size == 0:
        data = np.zeros((0, len(names)))
    return {n: data[:, i] for i, n in enumerate(names)}


def match_faults(truth: Iterable[Mapping[str, Any]], events: Iterable[Mapping[str, Any]]
                 ) -> tuple[list[dict[str, Any]], int, int]:
    """Fault table, false alarms and wrong isolations (rules in the module docstring)."""
    faults = [dict(motor=r["motor"], type=r.get("type"), injected_s=float(r["t_s"]),
                   detected_s=None, isolated_s=None, isolated_motor=None, correct=False,
                   latency_s=None, channel=None)
              for r in truth if r.get("kind") == "fault_injected" and r.get("type") != "ok"]
    faults.sort(key=lambda f: f["injected_s"])
    false_alarms = 0
    wrong = 0
    for e in sorted(events, key=lambda e: float(e["t_s"])):
        t = float(e["t_s"])
        pending = [f for f in faults if f["injected_s"] <= t + 1e-9 and f["isolated_s"] is None]
        if e.get("kind") == "fault_detected":
            if not pending:
                false_alarms += 1
            for f in pending:
                if f["detected_s"] is None:
                    f["detected_s"] = t
        elif e.get("kind") == "fault_isolated":
            motor = e.get("motor")
            same = [f for f in pending if f["motor"] == motor]
            target = same[0] if same else (pending[0] if pending else None)
            if target is None:
                wrong += 1
                continue
            target.update(isolated_s=t, isolated_motor=motor, correct=bool(same),
                          latency_s=t - target["injected_s"], channel=e.get("source"))
            if target["detected_s"] is None:
                target["detected_s"] = t
            if not same:
                wrong += 1
    for f in faults:
        for k in ("injected_s", "detected_s", "isolated_s", "latency_s"):
            f[k] = _round(f[k])
    return faults, false_alarms, wrong


HOLD_TOLERANCE_M = 0.02  # the hold phase starts when the climb first comes this close


def _hold_window(t: np.ndarray, height_m: np.ndarray, flight: Mapping[str, Any]) -> tuple[float | None, float]:
    """(start, end) of the altitude-hold phase of the plan, from the true height."""
    target = float(flight.get("altitude_m", 0.0))
    takeoff = float(flight.get("takeoff_s", 0.0))
    end = float(flight.get("land_s", math.inf) or math.inf)
    reached = np.nonzero((t >= takeoff) & (t <= end) & (height_m >= target - HOLD_TOLERANCE_M))[0]
    if target <= 0.0 or len(reached) == 0:
        return None, end
    return float(t[reached[0]]), end


def summarize(scenario: Any, truth: Iterable[Any], events: Iterable[Any], state_csv: str | Path,
              wall_time_s: float, *, seed: int | None = None, sim_time_s: float | None = None) -> dict[str, Any]:
    """The ``summary.json`` document of a run.

    Parameters
    ----------
    scenario
        The scenario (``sitl.scenario.Scenario`` or a mapping with ``name``, ``seed``,
        ``flight.takeoff_s``, ``flight.altitude_m``).
    truth
        Records of ``truth.jsonl`` (dicts).
    events
        The service's events (``Event`` objects or the dicts of ``events.jsonl``).
    state_csv
        Path of the run's ``state.csv`` (true state, 100 Hz).
    wall_time_s
        Wall-clock duration of the run (s).
    seed, sim_time_s
        Override the scenario's seed / the simulated time (default: last state row).
    """
    sc = _as_dict(scenario)
    truth_l = [_as_dict(r) for r in truth]
    events_l = [_as_dict(e) for e in events]
    flight = sc.get("flight", {})
    faults, false_alarms, wrong = match_faults(truth_l, events_l)
    crash = next((r for r in truth_l if r.get("kind") == "crash"), None)
    st = read_state_csv(state_csv)
    t = st.get("t_s", np.zeros(0))
    z0 = float(st["z_m"][0]) if len(t) else 0.0
    alt_err = None
    if len(t):
        height = z0 - st["z_m"]
        h0, h1 = _hold_window(t, height, flight)
        m = (t >= (h0 if h0 is not None else math.inf)) & (t <= h1)
        if m.any():
            alt_err = float(np.max(np.abs(height[m] - float(flight.get("altitude_m", 0.0)))))
    tilt = None
    t_takeoff = float(flight.get("takeoff_s", 0.0))
    t_down = next((float(r["t_s"]) for r in truth_l if r.get("kind") in ("touchdown", "crash")
                   and float(r["t_s"]) > t_takeoff), math.inf)
    if len(t):
        m = (t >= t_takeoff) & (t <= t_down)
        if m.any():
            c = np.clip(np.cos(st["roll_rad"][m]) * np.cos(st["pitch_rad"][m]), -1.0, 1.0)
            tilt = float(np.degrees(np.max(np.arccos(c))))
    sim_t = float(sim_time_s) if sim_time_s is not None else (float(t[-1]) if len(t) else 0.0)
    failed_final = next((list(e.get("failed", [])) for e in reversed(events_l)
                         if e.get("kind") == "mixer_switched"), [])
    modes = []
    for e in events_l:
        if e.get("kind") == "mode_changed" and e.get("mode") not in modes:
            modes.append(e.get("mode"))
    return {
        "scenario": sc.get("name"),
        "seed": int(seed if seed is not None else sc.get("seed", 0)),
        "survived": crash is None,
        "crashed": crash is not None,
        "crash_reason": crash.get("reason") if crash else None,
        "landed": any(e.get("kind") == "landed" for e in events_l),
        "faults": faults,
        "false_alarms": false_alarms,
        "wrong_isolations": wrong,
        "max_altitude_error_m": _round(alt_err),
        "max_tilt_deg": _round(tilt, 3),
        "final_failed": failed_final,
        "modes": modes,
        "sim_time_s": _round(sim_t, 3),
        "wall_time_s": _round(wall_time_s, 3),
        "realtime_factor": _round(sim_t / wall_time_s, 1) if wall_time_s > 0 else None,
    }


def format_table(summary: Mapping[str, Any]) -> str:
    """A short human-readable table of a summary (what ``ftc simulate`` prints)."""
    s = summary
    lines = [f"scenario {s['scenario']}  seed {s['seed']}  "
             f"{'CRASHED (' + str(s.get('crash_reason')) + ')' if s['crashed'] else 'survived'}"
             f"{', landed' if s.get('landed') else ''}",
             f"{'motor':>5} {'type':>9} {'injected':>9} {'detected':>9} {'isolated':>9} {'as':>3} "
             f"{'latency':>8} {'channel':>8} {'correct':>8}"]
    for f in s["faults"]:
        def num(v: Any) -> str:
            return "-" if v is None else f"{v:.3f}"
        lines.append(f"{f['motor']:>5} {str(f['type']):>9} {num(f['injected_s']):>9} {num(f['detected_s']):>9} "
                     f"{num(f['isolated_s']):>9} {str(f['isolated_motor'] or '-'):>3} {num(f['latency_s']):>8} "
                     f"{str(f['channel'] or '-'):>8} "
                     f"{'yes' if f['correct'] else 'WRONG' if f['isolated_s'] is not None else 'MISSED':>8}")
    alt = s["max_altitude_error_m"]
    tilt = s["max_tilt_deg"]
    lines.append(f"false alarms {s['false_alarms']}  wrong isolations {s['wrong_isolations']}  "
                 f"max altitude error {'-' if alt is None else f'{alt:.3f} m'}  "
                 f"max tilt {'-' if tilt is None else f'{tilt:.2f} deg'}")
    rt = s["realtime_factor"]
    lines.append(f"sim {s['sim_time_s']:.1f} s in {s['wall_time_s']:.2f} s wall"
                 f" ({'-' if rt is None else f'{rt:.1f}'}x real time)")
    return "\n".join(lines)
