"""Aggregates of a campaign's ``results.jsonl``: the numbers of its ``summary.json``.

For every group of flights (by detector, by final-set status, by number of failed
motors, and by detector crossed with status and with rpm telemetry):

* ``survival_rate``: survived / flights, with its 95 % Wilson score interval
  (``survival_rate_ci95``: [low, high]);
* ``correct_isolation_rate``: faults isolated on the right motor / faults injected,
  with its Wilson interval;
* ``false_alarms`` (detections while no fault was pending) and ``wrong_isolations``,
  summed over the flights;
* ``latency_s``: ``p50``, ``p95`` and ``max`` of the isolation latency over the faults
  that were isolated (``null`` if none was); faults never isolated are counted apart
  as ``missed``.

Pure functions of the result lines: the same lines give the same summary.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

__all__ = ["WILSON_Z", "aggregate", "group_stats", "wilson_interval"]

#: z of a two-sided 95 % interval
WILSON_Z = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = WILSON_Z) -> tuple[float, float] | None:
    """The Wilson score interval of a binomial proportion; None when ``n`` is 0."""
    if n <= 0:
        return None
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2.0 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def _rate(k: int, n: int) -> tuple[float | None, list[float] | None]:
    ci = wilson_interval(k, n)
    return (round(k / n, 4) if n else None), ([round(ci[0], 4), round(ci[1], 4)] if ci else None)


def group_stats(lines: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """The statistics of one group of result lines (module docstring)."""
    lines = [r for r in lines if "error" not in r]
    n = len(lines)
    survived = sum(1 for r in lines if r.get("survived"))
    faults = [f for r in lines for f in r.get("faults", [])]
    correct = sum(1 for f in faults if f.get("correct"))
    lat = np.array([f["latency_s"] for f in faults if f.get("latency_s") is not None], dtype=float)
    surv_rate, surv_ci = _rate(survived, n)
    iso_rate, iso_ci = _rate(correct, len(faults))

    def pct(q: float) -> float | None:
        return round(float(np.percentile(lat, q)), 4) if lat.size else None

    return {
        "flights": n, "survived": survived, "survival_rate": surv_rate, "survival_rate_ci95": surv_ci,
        "faults": len(faults), "correct_isolations": correct,
        "correct_isolation_rate": iso_rate, "correct_isolation_rate_ci95": iso_ci,
        "isolated": int(lat.size), "missed": len(faults) - int(lat.size),
        "false_alarms": sum(int(r.get("false_alarms", 0)) for r in lines),
        "wrong_isolations": sum(int(r.get("wrong_isolations", 0)) for r in lines),
        "latency_s": {"p50": pct(50), "p95": pct(95), "max": round(float(lat.max()), 4) if lat.size else None},
    }


def _by(lines: list[Mapping[str, Any]], key: Callable[[Mapping[str, Any]], Any]) -> dict[str, Any]:
    groups: dict[Any, list[Mapping[str, Any]]] = {}
    for r in lines:
        groups.setdefault(key(r), []).append(r)
    return {str(k): group_stats(v) for k, v in sorted(groups.items(), key=lambda kv: kv[0])}


def _hz(r: Mapping[str, Any]) -> str:
    return f"{float(r['esc_telemetry_hz']):g}"


def aggregate(lines: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """``flights``, ``errors``, ``all`` and the groupings of ``summary.json`` (module docstring)."""
    lines = list(lines)
    ok = [r for r in lines if "error" not in r]
    by_det: dict[str, list[Mapping[str, Any]]] = {}
    for r in ok:
        by_det.setdefault(str(r["detector"]), []).append(r)
    return {
        "flights": len(lines),
        "errors": len(lines) - len(ok),
        "all": group_stats(ok),
        "by_detector": _by(ok, lambda r: r["detector"]),
        "by_status": _by(ok, lambda r: r["status"]),
        "by_size": _by(ok, lambda r: len(r["sequence"])),
        "by_detector_status": {d: _by(v, lambda r: r["status"]) for d, v in sorted(by_det.items())},
        "by_detector_esc_telemetry_hz": {d: _by(v, _hz) for d, v in sorted(by_det.items())},
    }
