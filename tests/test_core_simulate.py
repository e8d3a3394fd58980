"""``ftc simulate`` (CLI, files, exit codes) and the summary's matching rules."""

from __future__ import annotations

import json

import pytest

from ftc_service import cli
from ftc_service.harness import simulate
from ftc_service.offline.summary import format_table, match_faults, summarize

CONTRACT_FIELDS = {"scenario", "seed", "survived", "crashed", "faults", "false_alarms", "wrong_isolations",
                 "max_altitude_error_m", "max_tilt_deg", "sim_time_s", "wall_time_s", "realtime_factor"}
FAULT_FIELDS = {"motor", "type", "injected_s", "detected_s", "isolated_s", "isolated_motor", "correct",
                "latency_s", "channel"}


def short_scenario(tmp_path, body=""):
    path = tmp_path / "short.toml"
    path.write_text(f'''name = "short"
duration_s = 9.0
seed = 3
[flight]
takeoff_s = 0.5
altitude_m = 1.0
land_s = 6.0
[[faults]]
t_s = 4.0
motor = 7
type = "off"
[sitl]
esc_telemetry_hz = 100
{body}''')
    return path


def test_simulate_writes_the_files_and_prints_summary_json(tmp_path, capsys):
    out = tmp_path / "run"
    rc = cli.main(["simulate", "--scenario", str(short_scenario(tmp_path)), "--out", str(out), "--json"])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    on_disk = json.loads((out / "summary.json").read_text())
    assert printed == on_disk
    assert CONTRACT_FIELDS <= set(printed) and printed["scenario"] == "short" and printed["seed"] == 3
    (f,) = printed["faults"]
    assert set(f) == FAULT_FIELDS and f["correct"] and f["channel"] == "esc"
    for name in ("events.jsonl", "truth.jsonl", "state.csv"):
        assert (out / name).stat().st_size > 0
    truth = [json.loads(line) for line in (out / "truth.jsonl").read_text().splitlines()]
    assert any(r["kind"] == "fault_injected" and r["motor"] == 7 for r in truth)


def test_simulate_seed_and_esc_override_and_the_table(tmp_path, capsys):
    rc = cli.main(["simulate", "--scenario", str(short_scenario(tmp_path)), "--out", str(tmp_path / "o"),
                   "--seed", "5", "--esc-telemetry-hz", "0"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "scenario short  seed 5" in text and "observer" in text and "false alarms 0" in text
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["seed"] == 5 and s["esc_telemetry_hz"] == 0 and s["faults"][0]["channel"] == "observer"


@pytest.mark.parametrize("argv", [
    ["--scenario", "no-such-scenario"],
    ["--scenario", "paper-iros2015", "--seed", "-1"],
    ["--scenario", "paper-iros2015", "--esc-telemetry-hz", "-5"],
])
def test_bad_input_exits_2(argv, tmp_path, capsys):
    assert cli.main(["simulate", *argv, "--out", str(tmp_path)]) == 2
    assert "ftc simulate:" in capsys.readouterr().err


def test_an_unknown_airframe_or_an_unwritable_out_exits_2_with_a_message(tmp_path, capsys):
    # both used to end in a traceback (an uncaught AirframeError / FileExistsError)
    text = short_scenario(tmp_path).read_text().replace("seed = 3\n", 'seed = 3\nairframe = "no_such_frame"\n')
    (tmp_path / "bad_airframe.toml").write_text(text)
    assert cli.main(["simulate", "--scenario", str(tmp_path / "bad_airframe.toml"),
                     "--out", str(tmp_path / "o")]) == 2
    assert "unknown airframe 'no_such_frame'" in capsys.readouterr().err
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    assert cli.main(["simulate", "--scenario", str(short_scenario(tmp_path)), "--out", str(a_file)]) == 2
    err = capsys.readouterr().err
    assert "ftc simulate: cannot write the output directory" in err and "--out" in err


def test_unknown_keys_are_errors(tmp_path, capsys):
    bad_cfg = tmp_path / "core.toml"
    bad_cfg.write_text("[observer]\ngain = 3\n")
    assert cli.main(["simulate", "--scenario", "paper-iros2015", "--core-config", str(bad_cfg),
                     "--out", str(tmp_path)]) == 2
    assert "gain" in capsys.readouterr().err
    assert cli.main(["simulate", "--scenario", str(short_scenario(tmp_path, "colour = 1\n")),
                     "--out", str(tmp_path)]) == 2


def test_core_config_file_is_applied(tmp_path):
    cfg = tmp_path / "core.toml"
    cfg.write_text("use_esc = false\n[isolation]\nholdoff_s = 0.4\n")
    s = simulate.run_simulation(str(short_scenario(tmp_path)), tmp_path / "o",
                                core_config=simulate.load_core_config(cfg))
    assert s["faults"][0]["channel"] == "observer"      # rpm telemetry ignored


@pytest.mark.parametrize("summary, code", [({"crashed": True, "wrong_isolations": 0}, 1),
                                           ({"crashed": False, "wrong_isolations": 1}, 1),
                                           ({"crashed": False, "wrong_isolations": 0}, 0)])
def test_exit_code_1_on_a_crash_or_a_wrong_isolation(summary, code, monkeypatch, tmp_path, capsys):
    full = {"scenario": "x", "seed": 1, "survived": not summary["crashed"], "faults": [], "false_alarms": 0,
            "max_altitude_error_m": None, "max_tilt_deg": None, "sim_time_s": 1.0, "wall_time_s": 0.1,
            "realtime_factor": 10.0, **summary}
    monkeypatch.setattr(simulate, "run_simulation", lambda *a, **k: full)
    assert cli.main(["simulate", "--scenario", "paper-iros2015", "--out", str(tmp_path)]) == code


def test_match_faults_rules():
    truth = [{"t_s": 1.0, "kind": "fault_injected", "motor": 6, "type": "off"},
             {"t_s": 2.0, "kind": "fault_injected", "motor": 2, "type": "off"},
             {"t_s": 3.0, "kind": "fault_injected", "motor": 4, "type": "off"},
             {"t_s": 3.5, "kind": "fault_cleared", "motor": 4, "type": "ok"}]
    events = [{"t_s": 0.5, "kind": "fault_detected", "source": "observer"},          # nothing pending
              {"t_s": 1.04, "kind": "fault_detected", "source": "observer"},
              {"t_s": 1.05, "kind": "fault_isolated", "motor": 6, "source": "observer"},
              {"t_s": 2.02, "kind": "fault_detected", "motor": 2, "source": "esc"},
              {"t_s": 2.02, "kind": "fault_isolated", "motor": 1, "source": "esc"},   # wrong motor
              {"t_s": 2.5, "kind": "fault_isolated", "motor": 8, "source": "observer"}]  # nothing pending
    faults, false_alarms, wrong = match_faults(truth, events)
    assert false_alarms == 1 and wrong == 2
    f6, f2, f4 = faults
    assert f6["correct"] and f6["latency_s"] == 0.05 and f6["detected_s"] == 1.04 and f6["channel"] == "observer"
    assert not f2["correct"] and f2["isolated_motor"] == 1 and f2["channel"] == "esc"
    assert f4["isolated_s"] is None and f4["latency_s"] is None and not f4["correct"]
    table = format_table({"scenario": "x", "seed": 1, "crashed": False, "faults": faults,
                          "false_alarms": 1, "wrong_isolations": 2, "max_altitude_error_m": None,
                          "max_tilt_deg": None, "sim_time_s": 1.0, "wall_time_s": 1.0,
                          "realtime_factor": 1.0}).splitlines()
    assert table[1].split()[-1] == "correct"
    assert [row.split()[-1] for row in table[2:5]] == ["yes", "WRONG", "MISSED"]


def test_summary_extremes_use_the_plan_s_hold_window_and_take_off_to_touchdown(tmp_path):
    csv = tmp_path / "state.csv"
    rows = ["t_s,z_m,roll_rad,pitch_rad"]
    for k in range(0, 1001):
        t = k * 0.01
        # climbing (not yet within 2 cm of 1 m) until 3.0 s; 0.1 m high while holding; 1.4 m after land_s
        z = -0.9 if 2.0 <= t < 3.0 else (-1.1 if 3.0 <= t < 8.0 else (-1.4 if 8.0 <= t < 8.5 else 0.0))
        roll = 0.5 if t < 1.0 else (0.1 if 5.0 <= t < 5.1 else 0.0)          # tilt before take-off ignored
        rows.append(f"{t:.2f},{z},{roll},0.0")
    csv.write_text("\n".join(rows) + "\n")
    events = [{"t_s": 3.0, "kind": "mode_changed", "mode": "hover"},
              {"t_s": 8.0, "kind": "mode_changed", "mode": "landing"}]
    truth = [{"t_s": 9.0, "kind": "touchdown"}]
    s = summarize({"name": "w", "seed": 4, "flight": {"takeoff_s": 1.5, "altitude_m": 1.0, "land_s": 7.99}},
                  truth, events, csv,
                  2.0)
    assert s["max_altitude_error_m"] == pytest.approx(0.1)
    assert s["max_tilt_deg"] == pytest.approx(5.73, abs=0.01)
    assert s["sim_time_s"] == 10.0 and s["realtime_factor"] == 5.0 and s["survived"] and not s["landed"]
