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
* a ``fault_compensated`` event (a partial loss flown on with its estimated effectiveness,
  the rotor kept running) is no isolation: it gives the pending fault on that motor
  ``compensated_s``, ``compensated_motor`` and ``effectiveness``, and a fault pending
  meanwhile ``wrong_compensated`` (a count) where it names a motor without a fault.
* ``false_alarms`` counts ``fault_detected`` events while no fault was pending.
* ``max_altitude_error_m`` is the largest distance of the true height from the plan
  altitude while the plan holds it: from the moment the true height first comes within
  2 cm of the plan altitude after take-off to the plan's ``land_s`` (or the end). The
  window comes from the plan and the truth only, never from the service's own reports,
  so a service that never says "hover" is still judged.
  A plan with waypoints changes altitude on its legs: there it is ``null`` and
  ``max_path_error_m`` judges the flight.
* ``max_path_error_m`` is the largest distance of the true position from the plan's
  path: the polyline from the take-off point up to ``altitude_m``, through the
  waypoints and straight down to the ground below the last one (a plan without
  waypoints: up and down over the take-off point), from the take-off to the final
  touchdown, or to ``land_s`` when the plan gives one (it lands wherever it is then).
* ``max_tilt_deg`` is the largest true tilt ``acos(cos roll cos pitch)`` from the
  take-off (the plan's ``takeoff_s``) to the final touchdown or crash (or the end): a
  brief "touchdown" right after lift-off (wind, a bounce) does not close the window.
* ``outcome``: ``crashed`` (a crash record), ``landed_parachute`` (the final
  touchdown under an open canopy), ``landed`` (the final touchdown without one, or
  the vehicle never left the ground), ``airborne`` (still flying at the end of the run).
  ``touchdown_speed_m_s`` (vertical, what the plant judges) and ``touchdown_ned_m``
  ([n, e, d], m) are those of the final touchdown (the one that ended the last flight:
  a bounce of less than 1 s after it is no new flight) or ground impact (``null`` for
  a vehicle still airborne); ``parachute_s`` is the first time
  the service commanded a release (its ``parachute_release`` event, else the plant's
  record of the request; ``null`` if never).
"""

from __future__ import annotations

__all__ = ["distance_to_path", "format_table", "match_faults", "plan_path", "read_jsonl", "read_state_csv", "summarize"]

import json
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


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """The records of a JSON-lines log (``truth.jsonl``, ``events.jsonl``): [] if the file is
    missing; a torn line (the last one of a killed run) is skipped."""
    path = Path(path)
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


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
        elif e.get("kind") == "fault_compensated":
            _match_compensation(faults, pending, e)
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


def _match_compensation(faults: list[dict[str, Any]], pending: list[dict[str, Any]], e: Mapping[str, Any]) -> None:
    """A partial loss compensated (``fault_compensated``): the first one on a pending fault's
    motor gives that fault ``compensated_s``, ``compensated_motor`` and ``effectiveness``
    (the estimate), and each gives it ``effectiveness_final`` (the last estimate: a rotor
    that gives more than estimated is estimated anew); one on a motor without a fault
    counts in ``wrong_compensated`` of the earliest pending fault (or of the last fault).
    Faults without a compensation get no such keys."""
    motor = e.get("motor")
    same = [f for f in pending if f["motor"] == motor]
    if same:
        if "compensated_s" not in same[0]:
            same[0].update(compensated_s=_round(float(e["t_s"])), compensated_motor=motor,
                           effectiveness=e.get("effectiveness"))
        same[0]["effectiveness_final"] = e.get("effectiveness")
        return
    if any(f["motor"] == motor for f in faults):
        return          # a new estimate for a fault isolated already
    target = pending[0] if pending else (faults[-1] if faults else None)
    if target is not None:
        target["wrong_compensated"] = target.get("wrong_compensated", 0) + 1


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


def plan_path(flight: Mapping[str, Any]) -> np.ndarray:
    """The plan's path (k, 3): north, east, altitude above the take-off point (module docstring)."""
    alt = float(flight.get("altitude_m", 0.0))
    pts = [(0.0, 0.0, 0.0), (0.0, 0.0, alt)]
    for wp in flight.get("waypoints", ()) or ():
        w = _as_dict(wp)
        pts.append((float(w.get("north_m", 0.0)), float(w.get("east_m", 0.0)), float(w["alt_m"])))
    pts.append((pts[-1][0], pts[-1][1], 0.0))
    return np.array(pts, dtype=float)


def distance_to_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance (m) of each row of ``points`` (n, 3) from the polyline ``path`` (k, 3)."""
    best = np.full(len(points), np.inf)
    for a, b in zip(path[:-1], path[1:]):
        d = b - a
        length2 = float(d @ d)
        s = np.zeros(len(points)) if length2 == 0.0 else np.clip(((points - a) @ d) / length2, 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + s[:, None] * d), axis=1))
    return best


#: an airborne spell shorter than this (a bounce at touchdown, a hop at lift-off) is not a flight
HOP_S = 1.0


def _outcome(truth: list[dict[str, Any]], t_takeoff: float) -> dict[str, Any]:
    """outcome, touchdown_speed_m_s, touchdown_ned_m (module docstring)."""
    crash = next((r for r in truth if r.get("kind") == "crash"), None)
    final = None
    up: float | None = None
    flew = False
    for r in sorted((r for r in truth if r.get("kind") in ("takeoff", "touchdown")), key=lambda r: float(r["t_s"])):
        t = float(r["t_s"])
        if r["kind"] == "takeoff":
            up, flew = t, True
        elif t >= t_takeoff and (final is None or up is None or t - up >= HOP_S):
            final = r     # the touchdown that ends a flight (a bounce after it does not replace it)
    if crash is not None:
        outcome, final = "crashed", crash
    elif final is not None and (up is None or float(final["t_s"]) >= up or _last_up_is_hop(truth, up)):
        outcome = "landed_parachute" if final.get("parachute") else "landed"
    else:
        outcome = "airborne" if flew else "landed"
    speed = final.get("speed_m_s") if final is not None and outcome != "airborne" else None
    pos = final.get("pos_ned_m") if final is not None and outcome != "airborne" else None
    return {"outcome": outcome, "touchdown_speed_m_s": _round(speed, 3),
            "touchdown_ned_m": [round(float(v), 3) for v in pos] if pos is not None else None}


def _last_up_is_hop(truth: list[dict[str, Any]], up: float) -> bool:
    """Did the last lift-off end in a touchdown within HOP_S (a bounce)?"""
    return any(r.get("kind") == "touchdown" and 0.0 <= float(r["t_s"]) - up < HOP_S for r in truth)


def _altitude_error_m(st: Mapping[str, np.ndarray], t: np.ndarray, z0: float,
                      flight: Mapping[str, Any]) -> float | None:
    """Largest height error over the hold window of a flight without waypoints (None: no window)."""
    alt_err = None
    if len(t) and not flight.get("waypoints"):
        height = z0 - st["z_m"]
        h0, h1 = _hold_window(t, height, flight)
        m = (t >= (h0 if h0 is not None else math.inf)) & (t <= h1)
        if m.any():
            alt_err = float(np.max(np.abs(height[m] - float(flight.get("altitude_m", 0.0)))))
    return alt_err


def _down_s(truth: list[dict[str, Any]], crash: dict[str, Any] | None, t_takeoff: float) -> float:
    """When the flight ended: the crash, else the last touchdown after take-off (inf: none)."""
    downs = [float(r["t_s"]) for r in truth if r.get("kind") in ("touchdown", "crash")
             and float(r["t_s"]) > t_takeoff]
    return max(downs) if downs and crash is None else (float(crash["t_s"]) if crash else math.inf)


def _tilt_and_path_errors(st: Mapping[str, np.ndarray], t: np.ndarray, z0: float, flight: Mapping[str, Any],
                          t_takeoff: float, t_down: float) -> tuple[float | None, float | None]:
    """Largest tilt (deg) from take-off to the end of the flight, and largest distance (m) to the
    planned path until the landing starts (None: no sample)."""
    tilt = path_err = None
    if len(t):
        m = (t >= t_takeoff) & (t <= t_down)
        if m.any():
            c = np.clip(np.cos(st["roll_rad"][m]) * np.cos(st["pitch_rad"][m]), -1.0, 1.0)
            tilt = float(np.degrees(np.max(np.arccos(c))))
        land_s = flight.get("land_s")
        m &= t <= (float(land_s) if land_s is not None else math.inf)
        if m.any():
            xs, ys = st.get("x_m", np.zeros(len(t))), st.get("y_m", np.zeros(len(t)))
            pts = np.stack([xs[m] - xs[0], ys[m] - ys[0], z0 - st["z_m"][m]], axis=1)
            path_err = float(np.max(distance_to_path(pts, plan_path(flight))))
    return tilt, path_err


def _parachute_s(events: list[dict[str, Any]], truth: list[dict[str, Any]]) -> float | None:
    """When the parachute was released: the service's event, else the plant's record (None: never)."""
    chute = next((float(e["t_s"]) for e in events if e.get("kind") == "parachute_release"), None)
    if chute is None:
        chute = next((float(r["t_s"]) for r in truth if r.get("kind") == "parachute_release"), None)
    return chute


def _final_failed(events: list[dict[str, Any]]) -> list[Any]:
    """The motors failed at the last allocation switch ([]: none)."""
    return next((list(e.get("failed", [])) for e in reversed(events) if e.get("kind") == "mixer_switched"), [])


def _modes(events: list[dict[str, Any]]) -> list[Any]:
    """The modes the service flew in, each once, in the order first entered."""
    modes = []
    for e in events:
        if e.get("kind") == "mode_changed" and e.get("mode") not in modes:
            modes.append(e.get("mode"))
    return modes


def summarize(scenario: Any, truth: Iterable[Any], events: Iterable[Any],
              state_csv: str | Path | Mapping[str, np.ndarray],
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
        Path of the run's ``state.csv`` (true state, 100 Hz), or its columns (a mapping).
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
    # the columns themselves (a mapping name -> array, e.g. sitl.truth.StateColumns) or the file
    st = state_csv if isinstance(state_csv, Mapping) else read_state_csv(state_csv)
    t = st.get("t_s", np.zeros(0))
    z0 = float(st["z_m"][0]) if len(t) else 0.0
    alt_err = _altitude_error_m(st, t, z0, flight)
    t_takeoff = float(flight.get("takeoff_s", 0.0))
    t_down = _down_s(truth_l, crash, t_takeoff)
    tilt, path_err = _tilt_and_path_errors(st, t, z0, flight, t_takeoff, t_down)
    chute = _parachute_s(events_l, truth_l)
    sim_t = float(sim_time_s) if sim_time_s is not None else (float(t[-1]) if len(t) else 0.0)
    modes = _modes(events_l)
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
        "max_path_error_m": _round(path_err),
        **_outcome(truth_l, t_takeoff),
        "parachute_s": _round(chute),
        "final_failed": _final_failed(events_l),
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
