"""``ftc bench standin``: the cases' timing and the calibration table, on known answers."""

from __future__ import annotations

import json

import pytest

from ftc_service.harness.bench_standin import calibration_table, markdown, read_real, standin_scenario


def test_the_cases_fly_the_real_comparisons_timing():
    sc = standin_scenario((6, 2, 4, 8), seed=2)
    assert [(f.t_s, f.motor, f.type) for f in sc.faults] == [(18.0, 6, "off"), (26.0, 2, "off"),
                                                              (34.0, 4, "off"), (42.0, 8, "off")]
    assert sc.flight.altitude_m == 5.0 and sc.flight.land_s == 50.0 and sc.seed == 2
    assert sc.sitl.esc_telemetry_hz == 0.0


def _window(motor, tilt, loss):
    return {"motor": motor, "start_s": 0.0, "end_s": 1.0, "peak_tilt_deg": tilt, "altitude_loss_m": loss}


def test_the_table_pairs_case_and_seed_and_judges_survival_and_tilt(tmp_path):
    real_file = tmp_path / "results.jsonl"
    lines = [{"name": "ardupilot-6-2-s1", "outcome": "landed", "windows": [_window(6, 13.0, 0.1), _window(2, 20.0, 0.2)]},
             {"name": "octo-observer-6-2-s1", "outcome": "landed", "windows": []},
             {"name": "ardupilot-1-s1", "outcome": "aborted", "windows": [_window(1, 13.0, 0.1)]}]
    real_file.write_text("\n".join(json.dumps(x) for x in lines) + "\n{torn")
    real = read_real(real_file)
    assert sorted(real) == ["1-s1", "6-2-s1"]                  # ArduPilot alone only; a torn line skipped
    standin = [{"name": "standin-6-2-s1", "outcome": "landed", "windows": [_window(6, 10.4, 0.2), _window(2, 10.0, 0.1)]},
               {"name": "standin-1-s1", "outcome": "crashed", "windows": [_window(1, 9.0, 5.0)]},
               {"name": "standin-3-s1", "outcome": "landed", "windows": [_window(3, 9.0, 0.1)]}]
    rows = calibration_table(standin, real)
    first, second, aborted, missing = rows
    assert first["tilt_ratio"] == pytest.approx(0.8) and first["tilt_ok"] and first["survival_ok"]
    assert second["tilt_ratio"] == pytest.approx(0.5) and second["tilt_ok"] is False
    assert aborted["real_survived"] is None and aborted["survival_ok"] is None   # an aborted flight says nothing
    assert missing["real_tilt_deg"] is None and missing["tilt_ok"] is None
    text = markdown(rows)
    assert "| 6-2-s1 | 2 (2) | yes / yes | 10.0 / 20.0 | 0.50 | 0.10 / 0.20 | yes | **no** |" in text
    assert "| 3-s1 | 1 (3) | yes / - | 9.0 / - | - |" in text
