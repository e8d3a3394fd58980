"""summary.json: outcome, touchdown, parachute time, the tilt window and the path error (known answers)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftc_service.offline.summary import distance_to_path, plan_path, summarize

COLUMNS = ("t_s", "x_m", "y_m", "z_m", "roll_rad", "pitch_rad")


def write_state(path, rows) -> None:
    with path.open("w", encoding="utf-8") as fh:
        fh.write(",".join(COLUMNS) + "\n")
        for r in rows:
            fh.write(",".join(f"{v:.6f}" for v in r) + "\n")


def flight(tmp_path, truth, events=(), flight_plan=None, tilt_at=5.0, tilt_rad=0.2):
    """A 10 s flight: up to 2 m over (0, 0), one tilted instant at ``tilt_at``."""
    rows = []
    for k in range(1001):
        t = k * 0.01
        h = 2.0 * min(1.0, max(0.0, t - 1.0)) if t < 8.0 else max(0.0, 2.0 - (t - 8.0) * 2.0)
        roll = tilt_rad if abs(t - tilt_at) < 1e-6 else 0.0
        rows.append((t, 0.0, 0.0, -h, roll, 0.0))
    write_state(tmp_path / "state.csv", rows)
    sc = {"name": "t", "seed": 1, "flight": flight_plan or {"takeoff_s": 1.0, "altitude_m": 2.0, "land_s": 8.0}}
    return summarize(sc, truth, list(events), tmp_path / "state.csv", 1.0)


def test_a_touchdown_right_after_lift_off_does_not_close_the_tilt_window(tmp_path):
    truth = [{"t_s": 1.01, "kind": "takeoff"}, {"t_s": 1.05, "kind": "touchdown", "speed_m_s": 0.0},
             {"t_s": 1.06, "kind": "takeoff"},
             {"t_s": 9.0, "kind": "touchdown", "speed_m_s": 0.4, "parachute": False, "pos_ned_m": [0.1, 0.2, 0.0]}]
    s = flight(tmp_path, truth)
    assert s["max_tilt_deg"] == pytest.approx(math.degrees(0.2), abs=1e-3)
    assert s["outcome"] == "landed"
    assert s["touchdown_speed_m_s"] == 0.4 and s["touchdown_ned_m"] == [0.1, 0.2, 0.0]
    assert s["parachute_s"] is None


def test_outcomes(tmp_path):
    chute = [{"t_s": 1.01, "kind": "takeoff"},
             {"t_s": 6.0, "kind": "parachute_release", "accepted": True},
             {"t_s": 9.0, "kind": "touchdown", "speed_m_s": 3.9, "parachute": True, "pos_ned_m": [1.0, 0.0, 0.0]}]
    s = flight(tmp_path, chute, events=[{"t_s": 5.98, "kind": "parachute_release"}])
    assert s["outcome"] == "landed_parachute" and s["touchdown_speed_m_s"] == 3.9
    assert s["parachute_s"] == 5.98                       # the service's command, not the plant's record
    assert flight(tmp_path, chute)["parachute_s"] == 6.0  # without the service's event: the plant's record
    crash = [{"t_s": 1.01, "kind": "takeoff"},
             {"t_s": 9.0, "kind": "crash", "reason": "impact", "speed_m_s": 4.5, "pos_ned_m": [0.0, 3.0, 0.0]}]
    s = flight(tmp_path, crash)
    assert s["outcome"] == "crashed" and s["touchdown_speed_m_s"] == 4.5 and s["touchdown_ned_m"] == [0.0, 3.0, 0.0]
    bounce = [{"t_s": 1.01, "kind": "takeoff"},
              {"t_s": 9.0, "kind": "touchdown", "speed_m_s": 0.9, "parachute": False, "pos_ned_m": [1.0, 2.0, 0.0]},
              {"t_s": 9.01, "kind": "takeoff"},
              {"t_s": 9.03, "kind": "touchdown", "speed_m_s": 0.01, "parachute": False, "pos_ned_m": [1.0, 2.0, 0.0]}]
    s = flight(tmp_path, bounce)
    assert s["outcome"] == "landed" and s["touchdown_speed_m_s"] == 0.9      # the impact, not the bounce's
    assert flight(tmp_path, [{"t_s": 1.01, "kind": "takeoff"}])["outcome"] == "airborne"
    assert flight(tmp_path, [])["outcome"] == "landed"     # never left the ground


def test_path_error_of_a_waypoint_plan(tmp_path):
    path = plan_path({"altitude_m": 10.0, "waypoints": [{"north_m": 30.0, "alt_m": 10.0}]})
    assert path.tolist() == [[0, 0, 0], [0, 0, 10], [30, 0, 10], [30, 0, 0]]
    pts = np.array([[15.0, 0.5, 10.0], [0.0, 0.0, 5.0], [31.0, 0.0, 3.0], [-1.0, 0.0, 12.0]])
    assert distance_to_path(pts, path) == pytest.approx([0.5, 0.0, 1.0, math.sqrt(5.0)])
    plan = {"takeoff_s": 1.0, "altitude_m": 2.0, "waypoints": [{"north_m": 0.0, "east_m": 0.0, "alt_m": 2.0}]}
    s = flight(tmp_path, [{"t_s": 1.01, "kind": "takeoff"}, {"t_s": 9.0, "kind": "touchdown", "speed_m_s": 0.4}],
               flight_plan=plan)
    assert s["max_altitude_error_m"] is None and s["max_path_error_m"] == pytest.approx(0.0, abs=1e-6)
