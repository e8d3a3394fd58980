"""Waypoint flights in closed loop (plant + core, ``ftc simulate``): faults on a leg, in the climb, in the descent."""

from __future__ import annotations

import numpy as np
import pytest

from ftc_service.harness.simulate import run_simulation
from ftc_service.offline.summary import distance_to_path, plan_path, read_state_csv
from sitl.scenario import ScenarioError, parse_scenario


def scenario(flight: dict, faults: list[dict], duration_s: float, sitl: dict | None = None):
    return parse_scenario({"name": "waypoints", "duration_s": duration_s, "seed": 1, "flight": flight,
                           "faults": faults, "sitl": sitl or {}})


def path_error(out, sc) -> tuple[np.ndarray, np.ndarray]:
    st = read_state_csv(out / "state.csv")
    pts = np.stack([st["x_m"], st["y_m"], -st["z_m"]], axis=1)
    return st["t_s"], distance_to_path(pts, plan_path(sc.flight.model_dump()))


def test_a_fault_mid_leg_at_10_m_and_3_m_s_is_isolated_and_the_track_recovers(tmp_path):
    # the leg runs from about 13 s to 25 s; motor 6 fails half way, observer alone (no rpm)
    sc = scenario({"takeoff_s": 1.0, "altitude_m": 10.0,
                   "waypoints": [{"north_m": 30.0, "east_m": 0.0, "alt_m": 10.0, "speed_m_s": 3.0}]},
                  [{"t_s": 19.0, "motor": 6, "type": "off"}], 50.0, {"esc_telemetry_hz": 0})
    s = run_simulation(sc, tmp_path, airframe=None)
    assert s["outcome"] == "landed" and s["wrong_isolations"] == 0 and s["false_alarms"] == 0
    assert s["faults"][0]["correct"] and s["faults"][0]["latency_s"] < 0.15
    t, err = path_error(tmp_path, sc)
    st = read_state_csv(tmp_path / "state.csv")
    at_fault = np.searchsorted(t, 19.0)
    assert 10.0 < st["x_m"][at_fault] < 20.0 and st["vx_m_s"][at_fault] == pytest.approx(3.0, abs=0.1)  # mid-leg
    assert err[(t >= 19.0) & (t < 21.0)].max() < 0.3     # the transient
    assert err[(t >= 21.0) & (t < 24.0)].max() < 0.05    # tracking recovered, still on the leg
    assert np.hypot(*np.subtract(s["touchdown_ned_m"][:2], [30.0, 0.0])) < 0.3
    assert s["max_path_error_m"] < 0.3


def test_faults_in_the_climb_and_the_descent_of_a_fast_high_flight(tmp_path):
    sc = scenario({"takeoff_s": 1.0, "altitude_m": 20.0,
                   "waypoints": [{"north_m": 40.0, "east_m": 20.0, "alt_m": 25.0, "speed_m_s": 5.0, "hold_s": 1.0}]},
                  [{"t_s": 12.0, "motor": 2, "type": "off"}, {"t_s": 40.0, "motor": 7, "type": "off"}], 70.0,
                  {"gusts": True, "wind_ned_m_s": [2.0, -1.0, 0.0]})
    s = run_simulation(sc, tmp_path)
    assert s["outcome"] == "landed" and s["wrong_isolations"] == 0
    assert all(f["correct"] for f in s["faults"]) and s["final_failed"] == [2, 7]
    st = read_state_csv(tmp_path / "state.csv")
    t = st["t_s"]
    climbing, descending = np.searchsorted(t, 12.0), np.searchsorted(t, 40.0)
    assert -st["vz_m_s"][climbing] > 1.5 and -st["vz_m_s"][descending] < -1.0     # climbing, descending
    assert s["max_path_error_m"] < 1.0 and s["max_tilt_deg"] < 20.0


def test_waypoints_are_validated():
    ok = {"takeoff_s": 1.0, "altitude_m": 10.0}
    with pytest.raises(ScenarioError, match="land_s"):
        scenario(ok, [], 30.0)                                   # no waypoints: land_s is needed
    with pytest.raises(ScenarioError, match="speed_m_s"):
        scenario({**ok, "waypoints": [{"north_m": 1.0, "alt_m": 5.0, "speed_m_s": 8.0}]}, [], 30.0)
    with pytest.raises(ScenarioError, match="alt_m"):
        scenario({**ok, "waypoints": [{"north_m": 1.0, "alt_m": 80.0}]}, [], 30.0)
    with pytest.raises(ScenarioError, match="bearing"):
        scenario({**ok, "waypoints": [{"north_m": 1.0, "alt_m": 5.0, "bearing": 3}]}, [], 30.0)
