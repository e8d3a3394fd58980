"""Ground-truth logs of a run: ``truth.jsonl`` (events) and ``state.csv`` (100 Hz state).

Both :mod:`sitl.endpoint` (``ftc sitl --log-dir``) and ``ftc simulate`` write them
through :class:`RunLogs`, so the two kinds of run can be compared line for line.
"""

from __future__ import annotations

__all__ = ["RunLogs", "StateCsvWriter", "TruthLog", "read_truth", "STATE_COLUMNS"]

import json
from pathlib import Path
from typing import IO, Any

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


class StateCsvWriter:
    """Write the true state at a fixed rate (default 100 Hz) of simulated time.

    Call :meth:`sample` after every ``plant.advance``: it writes one row each time the
    plant's time has reached the next multiple of ``1 / rate_hz`` (rows are the state
    at the sampling call, so with a control period dividing 10 ms the times are exact).
    """

    def __init__(self, path: Path, rate_hz: float = 100.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] | None = self.path.open("w", encoding="utf-8", newline="")
        self._fh.write(",".join(STATE_COLUMNS) + "\n")
        self._period_ns = round(1e9 / rate_hz)
        self._next_ns = 0

    def sample(self, plant: Plant) -> None:
        if self._fh is None:
            return
        t_ns = round(plant.t_s * 1e9)
        if t_ns < self._next_ns:
            return
        self._next_ns = (t_ns // self._period_ns + 1) * self._period_ns
        s = plant.truth
        values = [s.t_s, *s.pos_ned_m, *s.vel_ned_m_s, *s.euler_rad, *s.rates_rad_s,
                  *s.omega_rad_s, *s.thrust_n]
        self._fh.write(f"{values[0]:.4f}," + ",".join(f"{v:.9g}" for v in values[1:]) + "\n")

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


class RunLogs:
    """``truth.jsonl`` and ``state.csv`` in one directory, attached to one plant."""

    def __init__(self, log_dir: Path, state_rate_hz: float = 100.0) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.truth = TruthLog(self.log_dir / TRUTH_FILE)
        self.state = StateCsvWriter(self.log_dir / STATE_FILE, state_rate_hz)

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
