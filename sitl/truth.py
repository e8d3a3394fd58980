"""Ground-truth logs of a run: ``truth.jsonl`` (events) and ``state.csv`` (100 Hz state).

Both :mod:`sitl.endpoint` (``ftc sitl --log-dir``) and ``ftc simulate`` write them
through :class:`RunLogs`, so the two kinds of run can be compared line for line.
"""

from __future__ import annotations

__all__ = ["RunLogs", "StateColumns", "StateCsvWriter", "TruthLog", "read_truth", "STATE_COLUMNS"]

import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from sitl.plant import Plant

TRUTH_FILE = "truth.jsonl"
STATE_FILE = "state.csv"

STATE_COLUMNS = (
    ["t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s",
     "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s"]
    + [f"omega{i}_rad_s" for i in range(1, 9)]
    + [f"thrust{i}_n" for i in range(1, 9)]
)


class TruthLog:
    """Append truth records (dicts with ``t_s`` and ``kind``) to a JSONL file, flushed per line.

    An instance is a plant listener: ``plant.add_listener(TruthLog(path))``.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] | None = self.path.open("w", encoding="utf-8")

    def __call__(self, record: dict[str, Any]) -> None:
        self.write(record)

    def write(self, record: dict[str, Any]) -> None:
        if self._fh is None:
            return
        self._fh.write(json.dumps(record) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


# one row of state.csv: time to 0.1 ms, every other value to 9 significant digits
_ROW_FORMAT = "%.4f," + ",".join(["%.9g"] * (len(STATE_COLUMNS) - 1)) + "\n"


class StateColumns(Mapping[str, np.ndarray]):
    """The columns of the rows a :class:`StateCsvWriter` sampled, as ``state.csv`` holds them.

    Each value is rounded exactly as the CSV text rounds it (parsed back from that
    text), so a summary computed from these columns equals one computed from the
    file, to the bit. Columns are built when first asked for.
    """

    def __init__(self, rows: list[list[float]]) -> None:
        self._rows = rows
        self._cache: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._cache:
            i = STATE_COLUMNS.index(name)  # ValueError -> KeyError below
            fmt = "%.4f" if i == 0 else "%.9g"
            self._cache[name] = np.array([float(fmt % r[i]) for r in self._rows], dtype=float)
        return self._cache[name]

    def __contains__(self, name: object) -> bool:
        return name in STATE_COLUMNS

    def __iter__(self) -> Iterator[str]:
        return iter(STATE_COLUMNS)

    def __len__(self) -> int:
        return len(STATE_COLUMNS)


class StateCsvWriter:
    """Write the true state at a fixed rate (default 100 Hz) of simulated time.

    Call :meth:`sample` after every ``plant.advance``: it takes one row each time the
    plant's time has reached the next multiple of ``1 / rate_hz`` (rows are the state
    at the sampling call, so with a control period dividing 10 ms the times are exact).

    Rows are formatted and appended ``chunk_rows`` at a time (one format string per
    row, a buffered write per chunk): per-value formatting was about a third of an
    ``ftc simulate`` run. ``path=None`` writes no file; with ``keep=True`` the rows
    also stay in memory for :attr:`columns` (the summary reads them from there).
    """

    def __init__(self, path: Path | None, rate_hz: float = 100.0, *, keep: bool = False,
                 chunk_rows: int = 25) -> None:
        self.path = Path(path) if path is not None else None
        self._fh: IO[str] | None = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("w", encoding="utf-8", newline="")
            self._fh.write(",".join(STATE_COLUMNS) + "\n")
        self._period_ns = round(1e9 / rate_hz)
        self._next_ns = 0
        self._chunk_rows = max(1, int(chunk_rows))
        self._pending: list[list[float]] = []
        self._kept: list[list[float]] | None = [] if keep or self.path is None else None
        self._open = True

    def sample(self, plant: Plant) -> None:
        if not self._open:
            return
        t_ns = round(plant.t_s * 1e9)
        if t_ns < self._next_ns:
            return
        self._next_ns = (t_ns // self._period_ns + 1) * self._period_ns
        row = plant.state_row()
        if self._kept is not None:
            self._kept.append(row)
        if self._fh is not None:
            self._pending.append(row)
            if len(self._pending) >= self._chunk_rows:
                self._write_pending()

    def _write_pending(self) -> None:
        if self._fh is not None and self._pending:
            self._fh.write("".join([_ROW_FORMAT % tuple(r) for r in self._pending]))
        self._pending = []

    @property
    def columns(self) -> StateColumns:
        """The kept rows by column name (needs ``keep=True`` or ``path=None``)."""
        if self._kept is None:
            raise RuntimeError("this StateCsvWriter keeps no rows: create it with keep=True")
        return StateColumns(self._kept)

    def close(self) -> None:
        if self._fh is not None:
            self._write_pending()
            self._fh.close()
            self._fh = None
        self._open = False


class RunLogs:
    """``truth.jsonl`` and ``state.csv`` in one directory, attached to one plant."""

    def __init__(self, log_dir: Path, state_rate_hz: float = 100.0, *, keep_state: bool = False) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.truth = TruthLog(self.log_dir / TRUTH_FILE)
        self.state = StateCsvWriter(self.log_dir / STATE_FILE, state_rate_hz, keep=keep_state)

    def attach(self, plant: Plant) -> "RunLogs":
        """Listen to the plant's truth events and write its first state row; returns self."""
        plant.add_listener(self.truth)
        self.state.sample(plant)
        return self

    def sample(self, plant: Plant) -> None:
        self.state.sample(plant)

    def write(self, record: dict[str, Any]) -> None:
        """An extra truth record (e.g. the endpoint's counters when it stops)."""
        self.truth.write(record)

    def close(self) -> None:
        self.truth.close()
        self.state.close()


def read_truth(path: Path) -> list[dict[str, Any]]:
    """The records of a ``truth.jsonl`` file."""
    with Path(path).open(encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]
