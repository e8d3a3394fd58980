"""The figures of a campaign directory (``results.jsonl`` and ``summary.json`` of ``ftc campaign``).

Figures (PNG; sizes in :data:`CAMPAIGN_FIGURE_PX`):

* ``survival.png``: survival rate per detector and final-set status, with 95 % Wilson
  intervals;
* ``isolation.png``: correct-isolation rate per detector and status, likewise;
* ``latency.png``: the distribution of isolation latency per detector (isolated faults
  only; the number missed is written under each box);
* ``outcomes.png``: a matrix of outcomes over fault sequences (rows) and detectors
  (columns): the fraction of that cell's flights (its seeds, rpm rates, gaps, types and
  airframes together) that survived, with the count of flights whose every fault was
  isolated correctly.

Every detector flies octo-ftc's own flight controller; only detection and allocation
differ between them (the page says so).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ftc_service.offline.campaign_stats import aggregate
from ftc_service.offline.report_flight import _DPI, _figure, _save
from ftc_service.offline.report_html import Section, page, table

__all__ = ["CAMPAIGN_FIGURES", "CAMPAIGN_FIGURE_PX", "is_campaign_dir", "report_campaign"]

CAMPAIGN_FIGURE_PX = {"survival.png": (1000, 600), "isolation.png": (1000, 600), "latency.png": (1000, 600),
                      "outcomes.png": (1000, 1200)}
CAMPAIGN_FIGURES = tuple(CAMPAIGN_FIGURE_PX)
BASELINE_NOTE = ("Every detector flies octo-ftc's own flight controller; only fault detection and allocation "
                 "differ (octo: super-twisting observer, sign-table isolation and the ESC rpm channel with the "
                 "offline mixer table; px4 and ardupilot: re-implementations of those autopilots' documented "
                 "failure handling, stand-ins, not the autopilots (ardupilot's calibration against the real "
                 "ArduPilot: docs/core.md); none: nominal mixer, no detection; oracle: the true failed set at "
                 "injection).")


def is_campaign_dir(path: Path) -> bool:
    return (path / "results.jsonl").is_file()


def _lines(d: Path) -> list[dict[str, Any]]:
    from ftc_service.offline.campaign_results import read_results

    return read_results(d / "results.jsonl")[0]


def _rate_bars(path: Path, groups: dict[str, dict[str, Any]], key: str, title: str) -> Path:
    fig, axes = _figure()
    ax = axes[0, 0]
    dets = list(groups)
    statuses = sorted({s for g in groups.values() for s in g})
    width = 0.8 / max(1, len(statuses))
    x = np.arange(len(dets))
    for j, st in enumerate(statuses):
        vals, lo, hi = [], [], []
        for d in dets:
            g = groups[d].get(st)
            v = g[key] if g and g[key] is not None else np.nan
            ci = g[f"{key}_ci95"] if g and g[f"{key}_ci95"] else [np.nan, np.nan]
            vals.append(v)
            lo.append(v - ci[0] if np.isfinite(v) else 0.0)
            hi.append(ci[1] - v if np.isfinite(v) else 0.0)
        ax.bar(x + (j - (len(statuses) - 1) / 2) * width, vals, width, yerr=[lo, hi], capsize=3, label=st)
    ax.set_xticks(x, dets)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(key.replace("_", " "))
    ax.grid(axis="y", alpha=0.3)
    ax.legend(title="final set status", fontsize=8)
    ax.set_title(f"{title} (95 % Wilson intervals)", fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def _latency(path: Path, lines: list[dict[str, Any]], by_det: dict[str, Any]) -> Path:
    fig, axes = _figure()
    ax = axes[0, 0]
    dets = list(by_det)
    data = [[f["latency_s"] for r in lines if r["detector"] == d for f in r.get("faults", [])
             if f.get("latency_s") is not None] for d in dets]
    pos = [i + 1 for i, v in enumerate(data) if v]
    if pos:
        ax.boxplot([v for v in data if v], positions=pos, widths=0.6, showfliers=True)
    ax.set_xticks(range(1, len(dets) + 1),
                  [f"{d}\n{by_det[d]['isolated']} isolated, {by_det[d]['missed']} missed" for d in dets], fontsize=8)
    ax.set_xlim(0.4, len(dets) + 0.6)
    ax.set_ylabel("isolation latency (s)")
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("Isolation latency per detector (isolated faults only)", fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def _outcomes(path: Path, lines: list[dict[str, Any]]) -> tuple[Path, list[list[Any]]]:
    import matplotlib.pyplot as plt

    dets = sorted({r["detector"] for r in lines})
    seqs = sorted({tuple(r["sequence"]) for r in lines}, key=lambda s: (len(s), s))
    surv = np.full((len(seqs), len(dets)), np.nan)
    iso = np.zeros((len(seqs), len(dets)), dtype=int)
    total = np.zeros((len(seqs), len(dets)), dtype=int)
    index = {s: i for i, s in enumerate(seqs)}
    for r in lines:
        if "error" in r:
            continue
        i, j = index[tuple(r["sequence"])], dets.index(r["detector"])
        total[i, j] += 1
        surv[i, j] = (0.0 if np.isnan(surv[i, j]) else surv[i, j]) + (1.0 if r.get("survived") else 0.0)
        iso[i, j] += all(f.get("correct") for f in r.get("faults", [])) and bool(r.get("faults"))
    frac = np.where(total > 0, surv / np.maximum(total, 1), np.nan)
    w, h = CAMPAIGN_FIGURE_PX["outcomes.png"]
    fig = plt.figure(figsize=(w / _DPI, h / _DPI), dpi=_DPI)
    ax = fig.add_subplot(1, 1, 1)
    im = ax.imshow(frac, aspect="auto", cmap="RdYlGn", vmin=0.0, vmax=1.0, interpolation="nearest")
    fs = max(4, min(9, int(700 / max(1, len(seqs)))))
    if len(seqs) * len(dets) <= 600:
        for i in range(len(seqs)):
            for j in range(len(dets)):
                if total[i, j]:
                    ax.text(j, i, f"{int(surv[i, j])}/{total[i, j]} ({iso[i, j]})", ha="center", va="center",
                            fontsize=fs)
    ax.set_xticks(range(len(dets)), dets)
    ax.set_yticks(range(len(seqs)), ["-".join(str(m) for m in s) for s in seqs], fontsize=fs)
    ax.set_ylabel("failure sequence (motors in order)")
    ax.set_title("Survived / flights per sequence and detector (in brackets: flights with every fault "
                 "isolated correctly)", fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.04, label="survival rate")
    fig.tight_layout()
    rows = [["-".join(str(m) for m in s)] + [f"{int(surv[i, j]) if total[i, j] else 0}/{total[i, j]}"
                                              for j in range(len(dets))] for i, s in enumerate(seqs)]
    return _save(fig, path), [["sequence", *dets], *rows]


def _group_rows(groups: dict[str, Any]) -> list[list[Any]]:
    rows = []
    for name, g in groups.items():
        lat = g["latency_s"]
        rows.append([name, g["flights"], g["survival_rate"], g["survival_rate_ci95"], g["correct_isolation_rate"],
                     g["correct_isolation_rate_ci95"], lat["p50"], lat["p95"], lat["max"], g["missed"],
                     g["false_alarms"]])
    return rows


_GROUP_HEAD = ["group", "flights", "survival", "95% CI", "correct isolation", "95% CI", "latency p50 s",
               "p95 s", "max s", "missed", "false alarms"]


def report_campaign(d: Path, out: Path) -> dict[str, Any]:
    """Write the campaign figures and report.html of campaign directory ``d`` into ``out``."""
    lines = _lines(d)
    summary_path = d / "summary.json"
    meta = json.loads(summary_path.read_text(encoding="utf-8")) if summary_path.is_file() else {}
    agg = aggregate(lines)
    out.mkdir(parents=True, exist_ok=True)
    ok = [r for r in lines if "error" not in r]
    survival = _rate_bars(out / "survival.png", agg["by_detector_status"], "survival_rate",
                          "Survival rate per detector and final-set status")
    isolation = _rate_bars(out / "isolation.png", agg["by_detector_status"], "correct_isolation_rate",
                           "Correct isolation rate per detector and final-set status")
    latency = _latency(out / "latency.png", ok, agg["by_detector"])
    outcomes, matrix = _outcomes(out / "outcomes.png", ok)
    per_status = [[f"{det} / {st}", *row[1:]] for det, groups in agg["by_detector_status"].items()
                  for st, row in zip(groups, _group_rows(groups))]
    per_esc = [[f"{det} / rpm {hz} Hz", *row[1:]] for det, groups in agg["by_detector_esc_telemetry_hz"].items()
               for hz, row in zip(groups, _group_rows(groups))]
    sections = [
        Section("Survival", survival, table(_GROUP_HEAD, _group_rows(agg["by_detector"])) +
                table(_GROUP_HEAD, per_status)),
        Section("Correct isolation", isolation, table(_GROUP_HEAD, _group_rows(agg["by_status"])) +
                table(_GROUP_HEAD, _group_rows(agg["by_size"]))),
        Section("Isolation latency", latency, table(_GROUP_HEAD, per_esc)),
        Section("Outcomes over fault sequences", outcomes, table(matrix[0], matrix[1:])),
    ]
    name = meta.get("name", d.name)
    intro = (f"<p>Campaign <b>{name}</b>: {agg['flights']} flights ({agg['errors']} raised), "
             f"executor {meta.get('executor', '-')}, {meta.get('workers', '-')} workers, "
             f"{meta.get('wall_time_s', '-')} s.</p><p class=\"note\">{BASELINE_NOTE}</p>")
    (out / "report.html").write_text(page(f"octo-ftc campaign report: {name}", intro, sections), encoding="utf-8")
    return {"kind": "campaign", "dir": str(d), "out": str(out), "figures": list(CAMPAIGN_FIGURES),
            "report": str(out / "report.html"), "flights": agg["flights"], "by_detector": agg["by_detector"],
            "figure_px": {k: list(v) for k, v in CAMPAIGN_FIGURE_PX.items()}}
