"""``series.csv``: the control core's time series, for the flight report's figures.

``ftc simulate`` and the daemon (``ftc run --log-dir``) record, at a fixed rate of
vehicle time (default 100 Hz), what the core computed in each control period:

=================  ==========================================================
column             meaning
=================  ==========================================================
``t_s``            vehicle time (s), the same clock as events.jsonl / truth.jsonl
``mode``           the core's mode after the step (``hover``, ``landing``, ...)
``control_mode``   ``full`` | ``yaw_sacrificed`` | ``emergency``
``failed``         known failed motors, space separated (empty: none)
``r1`` .. ``r6``   the observer residuals (13): r1..r3 angles (rad), r4..r6 rates (rad/s)
``u1`` .. ``un``   the normalised thrust commands sent, motor 1..n, in [0, 1]
=================  ==========================================================

(n is the airframe's motor count, ``Airframe.n_motors``: eight for the octorotors.)
Beside it, ``series.json`` holds the rate, the column names, the detection
thresholds (``angle_threshold_rad``, ``rate_threshold_rad_s``) the residuals are
judged against and the airframe's ``max_speed_rad_s`` (a command c asks for the
steady rotor speed ``sqrt(c) * max_speed_rad_s``, thrust being proportional to the
speed squared). Each row is one buffered append (the operating system sees a write
per 8 KB of text), the only file access inside a control period; a killed run keeps
every row but the last few dozen.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["SERIES_FILE", "SERIES_META_FILE", "SeriesRecorder", "read_series", "series_columns"]

SERIES_FILE = "series.csv"
SERIES_META_FILE = "series.json"

_N_TEXT = 4


def series_columns(n_motors: int) -> list[str]:
    """The columns of series.csv for an airframe of ``n_motors`` motors."""
    return (["t_s", "mode", "control_mode", "failed"]
            + [f"r{i}" for i in range(1, 7)]
            + [f"u{i}" for i in range(1, n_motors + 1)])


def _row_format(n_columns: int) -> str:
    return "%.4f,%s,%s,%s," + ",".join(["%.6g"] * (n_columns - _N_TEXT)) + "\n"


def _name(value: Any) -> str:
    """An enum's value or a plain string."""
    return str(getattr(value, "value", value))


class SeriesRecorder:
    """Append the core's outputs to ``series.csv`` at ``rate_hz`` of vehicle time.

    Parameters
    ----------
    log_dir
        Directory for ``series.csv`` and ``series.json``.
    n_motors
        The airframe's motor count (the ``u`` columns).
    rate_hz
        Rows per second of vehicle time (a row is the first step at or after each tick).
    thresholds
        Extra series.json entries: ``angle_threshold_rad`` [3], ``rate_threshold_rad_s`` [3],
        ``max_speed_rad_s``.
    """

    def __init__(self, log_dir: str | Path, n_motors: int, rate_hz: float = 100.0, *,
                 thresholds: dict[str, Any] | None = None) -> None:
        d = Path(log_dir)
        d.mkdir(parents=True, exist_ok=True)
        self.path = d / SERIES_FILE
        columns = series_columns(n_motors)
        self._row_format = _row_format(len(columns))
        meta = {"rate_hz": rate_hz, "columns": columns, **(thresholds or {})}
        (d / SERIES_META_FILE).write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
        # appended: a restarted daemon logging into the same directory goes on in the same file
        self._fh: IO[str] | None = self.path.open("a", encoding="utf-8", newline="")
        if self._fh.tell() == 0:
            self._fh.write(",".join(columns) + "\n")
        self._period_s = 1.0 / rate_hz
        self._next_t = -np.inf
        self.error: str | None = None
        self._failed: tuple[int, ...] = ()
        self._failed_text = ""

    @classmethod
    def for_core(cls, log_dir: str | Path, core: Any, rate_hz: float = 100.0) -> "SeriesRecorder":
        """A recorder whose series.json carries ``core``'s detection thresholds and top rotor speed."""
        iso = getattr(getattr(core, "config", None), "isolation", None)
        meta: dict[str, Any] = {}
        if iso is not None:
            meta = {"angle_threshold_rad": list(iso.angle_threshold_rad),
                    "rate_threshold_rad_s": list(iso.rate_threshold_rad_s)}
        airframe = core.airframe
        meta["max_speed_rad_s"] = float(airframe.max_speed_rad_s)
        return cls(log_dir, airframe.n_motors, rate_hz, thresholds=meta)

    def record(self, out: Any) -> None:
        """Take one core output (``CoreOutput``) if its time has reached the next tick.

        A write that fails (disk full) stops the recording (:attr:`error` says why); the
        caller's loop goes on.
        """
        if self._fh is None:
            return
        t = float(out.t_s)
        if t < self._next_t:
            return
        self._next_t = t + self._period_s - 1e-9
        failed = tuple(out.failed)
        if failed != self._failed:
            self._failed, self._failed_text = failed, " ".join(str(int(m)) for m in failed)
        row = (t, _name(out.mode), _name(getattr(out, "control_mode", "")), self._failed_text,
               *np.asarray(out.residuals, dtype=float).tolist(), *np.asarray(out.controls, dtype=float).tolist())
        try:
            self._fh.write(self._row_format % row)  # a buffered append: the OS sees one write per 8 KB
        except OSError as err:
            self.error = f"{self.path}: {err}"
            self.close()

    def close(self) -> None:
        if self._fh is not None:
            fh, self._fh = self._fh, None
            try:
                fh.close()
            except OSError as err:
                self.error = f"{self.path}: {err}"


def read_series(log_dir: str | Path) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """``(columns, meta)`` of a directory's series.csv / series.json, or None if absent.

    Numeric columns are float arrays; ``mode``, ``control_mode`` and ``failed`` are
    lists of strings. A truncated last line (a killed run) is skipped.
    """
    d = Path(log_dir)
    path = d / SERIES_FILE
    if not path.is_file():
        return None
    meta_path = d / SERIES_META_FILE
    meta = json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.is_file() else {}
    with path.open(encoding="utf-8") as fh:
        names = fh.readline().strip().split(",")
        rows = [line.rstrip("\n").split(",") for line in fh if line.endswith("\n")]
    rows = [r for r in rows if len(r) == len(names)]
    cols: dict[str, Any] = {}
    for i, n in enumerate(names):
        vals = [r[i] for r in rows]
        if n in ("mode", "control_mode", "failed"):
            cols[n] = vals
        else:
            cols[n] = np.array([float(v) for v in vals], dtype=float)
    return cols, meta
