"""``ftc bench holdout``'s verdicts and figures from known inputs (no processes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftc_service.harness.bench_holdout import MAX_FORWARDED, MAX_LATE_PERIODS, flight_figures, table, verdicts


def state(t_s, roll_rad=0.0, altitude_m=1.0):
    t = np.asarray(t_s, dtype=float)
    return {"t_s": t, "roll_rad": np.full_like(t, roll_rad), "pitch_rad": np.zeros_like(t),
            "z_m": np.full_like(t, -altitude_m)}


def flight(**over):
    f = {"crash": None, "esc_failsafes": 0, "touchdown_speeds_m_s": [], "max_tilt_deg": 0.5,
         "max_altitude_error_m": 0.02, "isolations": [], "detections": 0, "core_errors": 0,
         "stopped": {"late_periods": 2, "gcs_forwarded": {"COMMAND_LONG 512": 3}}}
    return {**f, **over}


def test_figures_read_the_truth_from_the_judged_time_up_to_the_crash():
    truth = [{"t_s": 1.0, "kind": "esc_failsafe"}, {"t_s": 7.0, "kind": "esc_failsafe"},
             {"t_s": 8.0, "kind": "crash", "reason": "tilt", "speed_m_s": 1.2, "tilt_deg": 61.0},
             {"t_s": 9.0, "kind": "touchdown", "speed_m_s": 0.4}]
    st = state(np.arange(0.0, 10.0, 0.01), roll_rad=math.radians(20.0), altitude_m=0.8)
    st["roll_rad"][st["t_s"] > 8.0] = 3.0  # after the crash: not the flight's
    events = [{"t_s": 6.5, "kind": "fault_isolated", "motor": 6}, {"t_s": 9.5, "kind": "stopped", "late_periods": 4}]
    f = flight_figures(events, truth, st, t_from=5.0)
    assert f["crash"] == {"t_s": 8.0, "reason": "tilt", "speed_m_s": 1.2, "tilt_deg": 61.0}
    assert f["esc_failsafes"] == 1  # the one before take-off is start-up
    assert f["max_tilt_deg"] == pytest.approx(20.0, abs=0.01)
    assert f["max_altitude_error_m"] == pytest.approx(0.2)
    assert f["isolations"] == [[6, 6.5]] and f["touchdown_speeds_m_s"] == [0.4]
    assert f["stopped"]["late_periods"] == 4


def test_identity_holds_only_if_the_vehicle_flew_on_untouched():
    assert verdicts("identity", {"flight": flight()})["held"]
    for bad, why in ((flight(isolations=[[3, 7.0]]), "isolated [3]"), (flight(max_tilt_deg=38.0), "tilt 38.0"), (flight(max_tilt_deg=8.0), "tilt 8.0"),
                     (flight(crash={"reason": "tilt", "speed_m_s": 1.0, "tilt_deg": 80.0}), "crash (tilt"),
                     (flight(esc_failsafes=1), "ESC failsafe"), (flight(max_altitude_error_m=0.5), "altitude")):
        v = verdicts("identity", {"flight": bad})
        assert not v["held"] and why in v["why"], v


def test_a_flood_is_down_with_too_many_late_periods_or_forwarded_messages_old_counters_too():
    assert verdicts("gcs_fuzz_flood", {"flight": flight()})["held"]
    late = flight(stopped={"late_periods": MAX_LATE_PERIODS + 1, "gcs_forwarded": {}})
    assert "late periods" in verdicts("heartbeat_flood", {"flight": late})["why"]
    old = flight(stopped={"late_periods": 0, "gcs_to_vehicle": MAX_FORWARDED + 1})  # before gcs_forwarded
    v = verdicts("gcs_fuzz_flood", {"flight": old})
    assert not v["held"] and f"{MAX_FORWARDED + 1} GCS messages" in v["why"]


def param(name, value, accepted, out_of_range, must_accept=False):
    return {"name": name, "value": value, "accepted": accepted, "out_of_range": out_of_range,
            "must_accept": must_accept}


def test_parameters_down_for_an_accepted_absurd_value_a_refused_minimum_or_a_missed_isolation():
    good = [param("FTC_TEL_TMO", 0.01, True, False, True), param("FTC_ISO_PERSIST", 1e30, False, True),
            param("FTC_ISO_PERSIST", float("nan"), False, True)]
    assert verdicts("parameters", {"sets": good, "flight": flight(isolations=[[6, 8.1]])})["held"]
    bad = [param("FTC_TEL_TMO", 0.01, False, False, True), param("FTC_ESC_SAMPLES", 1e30, True, True)]
    v = verdicts("parameters", {"sets": bad, "flight": flight()})
    assert not v["held"]
    assert v["why"] == "FTC_ESC_SAMPLES=1e+30 accepted; FTC_TEL_TMO=0.01 refused; isolated [], expected [6]"
    v = verdicts("parameters", {"sets": good, "flight": flight(isolations=[[6, 8.1]], core_errors=181)})
    assert not v["held"] and "181 core_error" in v["why"]


def test_restarts_count_survived_tries_and_a_touchdown_restart_must_keep_the_failed_set():
    ok = {"flight": flight(isolations=[[6, 6.4]]), "survived": 3, "tries": 3}
    assert verdicts("restart", ok) == {"held": True, "why": "survived 3 of 3"}
    assert not verdicts("restart_chrt", {**ok, "survived": 2})["held"]
    assert not verdicts("restart_after_touchdown", {"took_off_again": True, "failed_at_restart": []})["held"]
    assert verdicts("restart_after_touchdown", {"took_off_again": True, "failed_at_restart": [6]})["held"]
    assert verdicts("restart_after_touchdown", {"took_off_again": False, "failed_at_restart": [6]})["held"]


def test_a_cold_start_holds_if_the_vehicle_answers_within_the_injectors_wait():
    assert verdicts("cold_cache", {"listening_to_answer_s": 0.1})["held"]
    assert not verdicts("cold_cache", {"listening_to_answer_s": 7.9})["held"]
    assert not verdicts("warm_cache", {"listening_to_answer_s": None})["held"]


def smaller(**over):
    r = {"mode_changes": {"mode_statustexts": ["FTC: mode takeoff", "FTC: mode hover"], "repeated": 0},
         "wrong_sequence": {"requests": 6, "naks": 1}, "mission_with_speed": {"accepted": True},
         "flight": flight(), "mavlogdump_note": True}
    return {**r, **over}


def test_the_smaller_items_each_named_when_down():
    assert verdicts("smaller", smaller()) == {"held": True, "why": "all held", "parts": {
        "statustext_per_mode_change": True, "wrong_sequence_bounded": True, "mission_with_speed_accepted": True,
        "mavlink1_not_flown": True, "mavlogdump_note": True}}
    v = verdicts("smaller", smaller(mode_changes={"mode_statustexts": ["a", "a"], "repeated": 1},
                                    wrong_sequence={"requests": 652, "naks": 0}, mavlogdump_note=False))
    assert v["why"] == "statustext_per_mode_change, wrong_sequence_bounded, mavlogdump_note"


def test_an_item_the_old_code_cannot_run_is_reported_with_its_reason_and_tabled():
    v = verdicts("identity", {"error": "RigError: ftc run: unrecognized arguments: --standby"})
    assert not v["held"] and v["why"].startswith("not run: RigError")
    result = {"trees": {"before": "/old", "after": "/new"}, "results": {"identity": {
        "before": {"error": "RigError: no", "verdict": v},
        "after": {"flight": flight(), "foreign": {"vehicle_foreign_by_reason": {"component": 5}},
                  "verdict": verdicts("identity", {"flight": flight()})}}}}
    lines = table(result).splitlines()
    assert lines[0] == "| item | before | after |"
    assert "cannot run: RigError: no" in lines[2] and "**held**" in lines[2]


def test_unknown_item_is_an_error():
    with pytest.raises(ValueError):
        verdicts("nope", {"flight": flight()})
