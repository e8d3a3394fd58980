"""Per-failure peak tilt and altitude loss (ftc_service/offline/fault_windows.py): known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftc_service.offline.fault_windows import fault_windows


def _state(t: np.ndarray, height_m: np.ndarray, roll_rad: np.ndarray) -> dict[str, np.ndarray]:
    return {"t_s": t, "z_m": -height_m, "roll_rad": roll_rad, "pitch_rad": np.zeros_like(t)}


def test_two_failures_split_the_flight_at_the_second() -> None:
    t = np.arange(0.0, 10.0, 0.01)
    # A dip of 0.3 m and a 10 deg roll after the first failure (t = 2 s), 0.1 m and
    # 20 deg after the second (t = 6 s); the vehicle hovers at 5 m otherwise.
    height = 5.0 - 0.3 * ((t > 2.5) & (t < 3.0)) - 0.1 * ((t > 7.0) & (t < 7.5))
    roll = np.radians(10.0) * ((t > 2.2) & (t < 2.4)) + np.radians(20.0) * ((t > 6.2) & (t < 6.3))
    first, second = fault_windows(_state(t, height, roll), [(6.0, 2), (2.0, 6)], end_s=9.0)
    assert (first.motor, first.start_s, first.end_s) == (6, 2.0, 6.0)
    assert first.peak_tilt_deg == pytest.approx(10.0, abs=1e-6)
    assert first.altitude_loss_m == pytest.approx(0.3, abs=1e-9)
    assert (second.motor, second.end_s) == (2, 9.0)
    assert second.peak_tilt_deg == pytest.approx(20.0, abs=1e-6)
    assert second.altitude_loss_m == pytest.approx(0.1, abs=1e-9)


def test_tilt_combines_roll_and_pitch() -> None:
    t = np.array([0.0, 1.0])
    state = {"t_s": t, "z_m": np.array([-5.0, -5.0]), "roll_rad": np.radians([0.0, 30.0]),
             "pitch_rad": np.radians([0.0, 40.0])}
    (window,) = fault_windows(state, [(0.0, 1)])
    expected = math.degrees(math.acos(math.cos(math.radians(30)) * math.cos(math.radians(40))))
    assert window.peak_tilt_deg == pytest.approx(expected, abs=1e-3)
    assert window.altitude_loss_m == 0.0


def test_a_window_without_samples_reports_none() -> None:
    t = np.array([0.0, 1.0])
    (window,) = fault_windows(_state(t, np.array([1.0, 1.0]), np.zeros(2)), [(5.0, 3)])
    assert window.peak_tilt_deg is None and window.altitude_loss_m is None
