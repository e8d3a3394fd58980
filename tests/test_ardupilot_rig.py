"""The ArduPilot rig's pure parts (ftc_service/harness/ardupilot): what it pins, what it plans,
how it judges. The flights themselves need a binary: tests/test_e2e_ardupilot_sitl.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ftc_service.harness.ardupilot.compare import flyable_doubles, plan, table
from ftc_service.harness.ardupilot.flight import FlightSpec
from ftc_service.harness.ardupilot.judge import judge
from ftc_service.harness.ardupilot.launch import ArdupilotMissing, find_binary, flight_params, write_params
from mixers.airframe import load_airframe
from mixers.ardupilot.curve import PINNED_PARAMS
from mixers.table import TableStatus, default_table


def test_flight_params_pin_the_frame_the_curve_and_the_outputs() -> None:
    airframe = load_airframe()
    alone, scripted = flight_params(airframe, scripted_mixer=False), flight_params(airframe, scripted_mixer=True)
    assert alone["FRAME_CLASS"] == 4 and scripted["FRAME_CLASS"] == 17 and scripted["SCR_ENABLE"] == 1
    assert "SCR_ENABLE" not in alone
    for params in (alone, scripted):
        assert {k: params[k] for k in PINNED_PARAMS} == PINNED_PARAMS
        assert [params[f"SERVO{k}_FUNCTION"] for k in range(1, 9)] == list(range(33, 41))
        assert params["MOT_THST_HOVER"] == pytest.approx(1 / 2.5)  # hover thrust / max thrust


def test_params_file_is_sorted_name_value_lines(tmp_path: Path) -> None:
    text = write_params(tmp_path / "a.parm", {"B": 2.0, "A": 0.15}).read_text()
    assert text == "A 0.15\nB 2\n"


def test_a_missing_binary_says_how_to_give_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OCTO_FTC_ARDUPILOT_SITL", raising=False)
    with pytest.raises(ArdupilotMissing, match="OCTO_FTC_ARDUPILOT_SITL"):
        find_binary()
    with pytest.raises(ArdupilotMissing, match="not an executable"):
        find_binary(tmp_path / "nope")


def test_doubles_are_the_table_s_flyable_pairs() -> None:
    table = default_table(load_airframe())
    pairs = flyable_doubles("coax_octo_paper")
    assert len(pairs) == 24 and len(set(pairs)) == 24
    assert all(table.entry(p).status in (TableStatus.CONTROLLABLE, TableStatus.YAW_SACRIFICED) for p in pairs)


def test_plan_flies_configurations_side_by_side_and_kills_only_the_daemon() -> None:
    flights = plan(["paper"], ["ardupilot", "octo-observer", "octo-rpm"], [1], FlightSpec(kill_daemon_after=2))
    assert [n for n, _ in flights] == ["ardupilot-6-2-4-8-s1", "octo-observer-6-2-4-8-s1", "octo-rpm-6-2-4-8-s1"]
    assert [(s.mixer, s.esc_telemetry_hz, s.kill_daemon_after) for _, s in flights] == [
        ("ardupilot", 0.0, None), ("octo", 0.0, 2), ("octo", 100.0, 2)]


def test_speedup_applies_only_to_the_flights_without_the_daemon() -> None:
    flights = plan(["first-two"], ["ardupilot", "octo-observer"], [1], FlightSpec(speedup=3.0))
    assert [s.speedup for _, s in flights] == [3.0, 1.0]


def test_resume_flies_only_what_is_missing_or_aborted_on_distinct_instances(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import asdict

    import ftc_service.harness.ardupilot.compare as compare_mod

    flights = plan(["singles"], ["ardupilot"], [1], FlightSpec())[:5]
    flown: list[tuple[str, int]] = []

    def fake_fly(spec: FlightSpec, run_dir: Path) -> dict:
        flown.append((run_dir.name, spec.instance))
        summary = {"spec": asdict(spec), "outcome": "landed", "error": None}
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "summary.json").write_text(json.dumps(summary))
        return summary

    monkeypatch.setattr(compare_mod, "fly", fake_fly)
    for name, spec, outcome in [(flights[0][0], flights[0][1], "landed"), (flights[2][0], flights[2][1], "aborted"),
                                (flights[3][0], FlightSpec(seed=9), "landed")]:   # another spec: flown again
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps({"spec": asdict(spec), "outcome": outcome}))
    results = compare_mod.compare(flights, tmp_path, jobs=2, first_instance=1, resume=True)
    # two at a time (in either order within a round), each on its own instance
    assert sorted(flown) == sorted(zip([flights[i][0] for i in (1, 2, 3, 4)], [1, 2, 1, 2]))
    assert [r["name"] for r in results] == [n for n, _ in flights]
    assert len((tmp_path / "results.jsonl").read_text().splitlines()) == 5


def _run_dir(tmp_path: Path) -> Path:
    (tmp_path / "physics").mkdir()
    (tmp_path / "daemon").mkdir()
    truth = [{"t_s": 10.0, "kind": "fault_injected", "motor": 6, "type": "off"},
             {"t_s": 10.075, "kind": "motor_output_idle", "motor": 6, "ardupilot_motor": 5, "pwm_us": 1150},
             {"t_s": 20.0, "kind": "fault_injected", "motor": 2, "type": "off"}]
    (tmp_path / "physics" / "truth.jsonl").write_text("".join(json.dumps(r) + "\n" for r in truth))
    events = [{"t_s": 10.06, "kind": "fault_isolated", "motor": 6, "source": "observer"},
              {"t_s": 10.07, "kind": "mixer_switched", "mask": 16, "attempts": 1, "confirm_latency_s": 0.004}]
    (tmp_path / "daemon" / "events.jsonl").write_text("".join(json.dumps(r) + "\n" for r in events))
    t = np.arange(0.0, 40.0, 0.01)
    height = 5.0 - 0.2 * ((t > 12) & (t < 13)) - 0.5 * ((t > 30) & (t < 31))   # the landing dip is past the hold
    rows = np.column_stack([t, 0 * t, 0 * t, -height, *(0 * t,) * 3, np.radians(3.0) * (t > 10), *(0 * t,) * 21])
    header = ",".join(["t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "roll_rad", "pitch_rad",
                       "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s"] + [f"o{i}" for i in range(16)])
    np.savetxt(tmp_path / "physics" / "state.csv", rows, delimiter=",", header=header, comments="")
    return tmp_path


def test_judge_reads_the_truth_and_the_daemon_s_events(tmp_path: Path) -> None:
    summary = judge(_run_dir(tmp_path), spec_dict={"mixer": "octo"}, error=None, exit_codes={}, hold_s=8.0)
    assert summary["outcome"] == "landed"
    first, second = summary["windows"]
    assert (first["motor"], first["altitude_loss_m"]) == (6, pytest.approx(0.2))
    assert (second["motor"], second["end_s"], second["altitude_loss_m"]) == (2, 28.0, 0.0)
    assert first["peak_tilt_deg"] == pytest.approx(3.0, abs=1e-3)
    assert [f["correct"] for f in summary["faults"]] == [True, False]   # motor 2 was never isolated
    assert summary["mixer_switches"] == [{"t_s": 10.07, "mask": 16, "attempts": 1, "confirm_latency_s": 0.004}]
    text = table([{**summary, "name": "octo-observer-6-2-s1"}])
    assert [f["mixer_effect_s"] for f in summary["faults"]] == [0.075, None]
    assert "| octo-observer-6-2-s1 | 6 | landed | 3.0 | 0.200 | 0.060 | True | 0.004 | 0.075 |" in text
