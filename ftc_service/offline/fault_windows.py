"""What each failure cost: peak tilt and altitude lost between one fault and the next.

The comparison of an autopilot with and without octo-ftc (docs/ardupilot.md) reports,
for every injected failure, the largest true tilt and the height lost in the window from
that failure to the next one (or to the end of the hover). Both come from the plant's
truth (``state.csv``), never from what a controller reports.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["FaultWindow", "fault_windows"]


@dataclass(frozen=True)
class FaultWindow:
    """One failure's window of the flight (times in plant seconds)."""

    motor: int
    start_s: float
    end_s: float
    peak_tilt_deg: float | None
    altitude_loss_m: float | None

    def to_dict(self) -> dict[str, Any]:
        """The window as a JSON-ready dict."""
        return asdict(self)


def _tilt_deg(roll_rad: NDArray[np.float64], pitch_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.degrees(np.arccos(np.clip(np.cos(roll_rad) * np.cos(pitch_rad), -1.0, 1.0)))


def fault_windows(state: Mapping[str, NDArray[np.float64]], faults: Sequence[tuple[float, int]],
                  end_s: float = math.inf) -> list[FaultWindow]:
    """Peak tilt (deg) and altitude loss (m) after each fault, until the next or ``end_s``.

    Parameters
    ----------
    state : the columns of ``state.csv`` (``t_s``, ``z_m`` (NED, down), ``roll_rad``, ``pitch_rad``)
    faults : (time s, motor) of each failure
    end_s : end of the last window (e.g. the start of the landing)

    The altitude loss is the height at the failure minus the lowest height in its window
    (0 if it never went below). A window without samples gives ``None`` for both.
    """
    t = np.asarray(state["t_s"], dtype=float)
    height = -np.asarray(state["z_m"], dtype=float)
    tilt = _tilt_deg(np.asarray(state["roll_rad"], dtype=float), np.asarray(state["pitch_rad"], dtype=float))
    ordered = sorted(faults)
    out = []
    for i, (start, motor) in enumerate(ordered):
        end = ordered[i + 1][0] if i + 1 < len(ordered) else end_s
        window = (t >= start) & (t < end)
        if not window.any():
            out.append(FaultWindow(motor, start, end, None, None))
            continue
        h0 = float(np.interp(start, t, height))
        out.append(FaultWindow(motor, start, end, round(float(tilt[window].max()), 3),
                               round(max(0.0, h0 - float(height[window].min())), 4)))
    return out
