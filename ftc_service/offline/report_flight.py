"""The figures of one flight, after the paper's (Saied et al., IROS 2015, section IV.B).

Inputs, each optional, from the flight's directory: ``state.csv`` and ``truth.jsonl``
(the plant's truth: ``ftc simulate``, ``ftc sitl --log-dir``), ``series.csv`` /
``series.json`` (the core's residuals, thresholds, modes, commands:
:mod:`ftc_service.runtime.series`), ``events.jsonl`` (the service's events) and
``summary.json``. Figures (PNG, :data:`FIGURE_PX` pixels each):

* ``motors.png`` (Fig. 3): each rotor's true speed (state.csv) with the speed the
  core's command asks for (``sqrt(u) * max_speed_rad_s`` from series.csv / .json);
* ``residuals.png`` (Figs. 4-5): r1..r3 on the angles and r4..r6 on the rates with
  their detection thresholds, fault injections (red) and isolations (green);
* ``altitude.png`` (Fig. 6): height above the take-off point and the mode changes;
* ``attitude.png`` (Fig. 7): roll, pitch and yaw (degrees).

A figure whose input file is missing says so in its own frame (still a PNG of the
documented size).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ftc_service.offline.report_html import Section, page, table

__all__ = ["FIGURE_PX", "FLIGHT_FIGURES", "is_flight_dir", "report_flight"]

#: width x height of every flight figure (pixels): 10 x 6 inches at 100 dpi
FIGURE_PX = (1000, 600)
_DPI = 100
FLIGHT_FIGURES = ("residuals.png", "attitude.png", "altitude.png", "motors.png")
_INPUTS = ("state.csv", "series.csv", "events.jsonl", "truth.jsonl", "summary.json")


def is_flight_dir(path: Path) -> bool:
    return any((path / f).is_file() for f in ("state.csv", "series.csv"))


def _figure(nrows: int = 1, ncols: int = 1, **kw: Any) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(FIGURE_PX[0] / _DPI, FIGURE_PX[1] / _DPI), dpi=_DPI,
                             squeeze=False, **kw)
    return fig, axes


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=_DPI, format="png")
    plt.close(fig)
    return path


def _missing(path: Path, title: str, what: str) -> Path:
    fig, ax = _figure()
    a = ax[0, 0]
    a.set_axis_off()
    a.text(0.5, 0.5, f"{title}\n\nno {what} in this directory", ha="center", va="center", fontsize=14)
    return _save(fig, path)


class _Flight:
    """The loaded inputs of one flight directory."""

    def __init__(self, d: Path) -> None:
        from ftc_service.runtime.series import read_series
        from ftc_service.offline.summary import match_faults, read_jsonl, read_state_csv

        self.dir = d
        self.state = read_state_csv(d / "state.csv") if (d / "state.csv").is_file() else None
        series = read_series(d)
        self.series: dict[str, Any] | None = series[0] if series is not None else None
        self.meta: dict[str, Any] = series[1] if series is not None else {}
        self.events = read_jsonl(d / "events.jsonl")
        self.truth = read_jsonl(d / "truth.jsonl")
        self.summary = json.loads((d / "summary.json").read_text(encoding="utf-8")) \
            if (d / "summary.json").is_file() else None
        self.injections = [r for r in self.truth if r.get("kind") == "fault_injected"]
        self.isolations = [e for e in self.events if e.get("kind") == "fault_isolated"]
        self.modes = [e for e in self.events if e.get("kind") == "mode_changed"]
        if self.summary is not None:
            self.faults = self.summary.get("faults", [])
        elif self.truth:
            self.faults = match_faults(self.truth, self.events)[0]
        else:
            self.faults = []

    @property
    def n_motors(self) -> int:
        """The airframe's motor count, from the columns the logs have (``u1..un`` of
        series.csv, else ``omega1..n`` of state.csv)."""
        if self.series is not None:
            return sum(1 for name in self.series if name[:1] == "u" and name[1:].isdigit())
        return sum(1 for name in (self.state or {}) if name.startswith("omega") and name.endswith("_rad_s"))

    def mark_faults(self, ax: Any, label: bool = False) -> None:
        for i, r in enumerate(self.injections):
            ax.axvline(float(r["t_s"]), color="tab:red", lw=0.8, alpha=0.8,
                       label="fault injected" if label and i == 0 else None)
        for i, e in enumerate(self.isolations):
            ax.axvline(float(e["t_s"]), color="tab:green", lw=0.8, ls="--", alpha=0.8,
                       label="fault isolated" if label and i == 0 else None)


def _residuals(f: _Flight, path: Path) -> Path:
    if f.series is None:
        return _missing(path, "Residuals (Figs. 4-5)", "series.csv")
    s = f.series
    fig, axes = _figure(2, 3, sharex=True)
    thr = list(f.meta.get("angle_threshold_rad", [None] * 3)) + list(f.meta.get("rate_threshold_rad_s", [None] * 3))
    names = ["r1 roll angle (rad)", "r2 pitch angle (rad)", "r3 yaw angle (rad)",
             "r4 roll rate (rad/s)", "r5 pitch rate (rad/s)", "r6 yaw rate (rad/s)"]
    for i in range(6):
        ax = axes[i // 3, i % 3]
        ax.plot(s["t_s"], s[f"r{i + 1}"], lw=0.7, color="tab:blue")
        if thr[i] is not None:
            ax.axhline(thr[i], color="k", ls=":", lw=0.8)
            ax.axhline(-thr[i], color="k", ls=":", lw=0.8)
        f.mark_faults(ax, label=i == 0)
        ax.set_title(names[i], fontsize=9)
        ax.grid(alpha=0.3)
        if i >= 3:
            ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    fig.suptitle("Observer residuals with detection thresholds (dotted)", fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def _attitude(f: _Flight, path: Path) -> Path:
    if f.state is None:
        return _missing(path, "Euler angles (Fig. 7)", "state.csv")
    st = f.state
    fig, axes = _figure(3, 1, sharex=True)
    for ax, key, name in zip(axes[:, 0], ("roll_rad", "pitch_rad", "yaw_rad"), ("roll", "pitch", "yaw")):
        ax.plot(st["t_s"], np.degrees(st[key]), lw=0.8)
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
        f.mark_faults(ax, label=name == "roll")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    axes[2, 0].set_xlabel("t (s)")
    fig.suptitle("Euler angles (true state)", fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def _altitude(f: _Flight, path: Path) -> Path:
    if f.state is None:
        return _missing(path, "Altitude (Fig. 6)", "state.csv")
    st = f.state
    fig, axes = _figure()
    ax = axes[0, 0]
    z0 = float(st["z_m"][0]) if len(st["z_m"]) else 0.0
    ax.plot(st["t_s"], z0 - st["z_m"], lw=1.0, label="height (true)")
    f.mark_faults(ax, label=True)
    top = float(np.max(z0 - st["z_m"])) if len(st["z_m"]) else 1.0
    for e in f.modes:
        t = float(e["t_s"])
        ax.axvline(t, color="tab:purple", lw=0.6, ls=":")
        ax.text(t, top * 1.02, str(e.get("mode")), rotation=90, fontsize=7, va="bottom", color="tab:purple")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("height above take-off (m)")
    ax.set_ylim(top=max(top * 1.35, 0.1))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.suptitle("Altitude and mode changes", fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def _motors(f: _Flight, path: Path) -> Path:
    if f.state is None and f.series is None:
        return _missing(path, "Motor speeds (Fig. 3)", "state.csv or series.csv")
    n = f.n_motors
    fig, axes = _figure(-(-n // 2), 2, sharex=True)
    w_max = f.meta.get("max_speed_rad_s")
    for i in range(n):
        ax = axes[i // 2, i % 2]
        if f.state is not None:
            ax.plot(f.state["t_s"], f.state[f"omega{i + 1}_rad_s"], lw=0.8, label="speed (true)")
        if f.series is not None and w_max:
            ax.plot(f.series["t_s"], np.sqrt(np.clip(f.series[f"u{i + 1}"], 0.0, 1.0)) * w_max, lw=0.6,
                    color="tab:orange", alpha=0.8, label="commanded speed")
        f.mark_faults(ax)
        ax.set_title(f"motor {i + 1} (rad/s)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=6, loc="lower left")
    fig.suptitle("Rotor speeds and the speeds commanded (sqrt(command) x top speed; the rotor follows with "
                 "its lag)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _fault_rows(f: _Flight) -> list[list[Any]]:
    return [[x.get("motor"), x.get("type"), x.get("injected_s"), x.get("detected_s"), x.get("isolated_s"),
             x.get("isolated_motor"), x.get("latency_s"), x.get("channel"),
             "yes" if x.get("correct") else ("WRONG" if x.get("isolated_s") is not None else "missed")]
            for x in f.faults]


def report_flight(d: Path, out: Path) -> dict[str, Any]:
    """Write the four figures and report.html of flight directory ``d`` into ``out``."""
    f = _Flight(d)
    out.mkdir(parents=True, exist_ok=True)
    figs = {"residuals.png": _residuals(f, out / "residuals.png"),
            "attitude.png": _attitude(f, out / "attitude.png"),
            "altitude.png": _altitude(f, out / "altitude.png"),
            "motors.png": _motors(f, out / "motors.png")}
    fault_table = table(["motor", "type", "injected s", "detected s", "isolated s", "as", "latency s",
                         "channel", "correct"], _fault_rows(f)) if f.faults else "<p>No fault injected.</p>"
    mode_table = table(["t s", "mode", "previous", "control"],
                       [[e.get("t_s"), e.get("mode"), e.get("previous"), e.get("control_mode")] for e in f.modes]) \
        if f.modes else "<p>No mode change recorded.</p>"
    s = f.summary or {}
    keys = ("scenario", "seed", "survived", "crashed", "crash_reason", "landed", "false_alarms",
            "wrong_isolations", "max_altitude_error_m", "max_tilt_deg", "final_failed", "sim_time_s",
            "realtime_factor", "esc_telemetry_hz", "detector")
    summary_table = table(["summary", "value"], [[k, s[k]] for k in keys if k in s]) if s else \
        "<p>No summary.json in this directory.</p>"
    thr = f.meta
    thr_rows = [["angles r1..r3 (rad)", thr.get("angle_threshold_rad")],
                ["rates r4..r6 (rad/s)", thr.get("rate_threshold_rad_s")]] if thr else []
    sections = [
        Section("Residuals (paper Figs. 4-5)", figs["residuals.png"],
                fault_table + (table(["threshold", "value"], thr_rows) if thr_rows else "")),
        Section("Euler angles (paper Fig. 7)", figs["attitude.png"], summary_table),
        Section("Altitude and modes (paper Fig. 6)", figs["altitude.png"], mode_table),
        Section("Rotor speeds and commands (paper Fig. 3)", figs["motors.png"]),
    ]
    present = [n for n in _INPUTS if (d / n).is_file()]
    intro = (f"<p>Flight directory <code>{d}</code>; inputs: {', '.join(present) or 'none'}. Vehicle time "
             "throughout (events, truth and state share the clock). Red lines: faults injected; green dashed: "
             "faults isolated.</p>")
    title = f"octo-ftc flight report: {s.get('scenario', d.name)}"
    (out / "report.html").write_text(page(title, intro, sections), encoding="utf-8")
    return {"kind": "flight", "dir": str(d), "out": str(out), "figures": list(FLIGHT_FIGURES),
            "report": str(out / "report.html"), "inputs": present, "faults": f.faults,
            "summary": f.summary, "figure_px": list(FIGURE_PX)}

