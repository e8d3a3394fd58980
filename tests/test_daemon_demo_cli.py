"""``ftc demo``'s bad input: exit code 2 and one line naming the problem, no traceback,
before any process starts."""

from __future__ import annotations

import pytest

from ftc_service.cli import main


@pytest.mark.parametrize("argv, expected", [
    (["--scenario", "no-such-scenario"], "unknown scenario 'no-such-scenario'"),
    (["--seed", "-1"], "--seed must be >= 0"),
    (["--timeout", "0"], "--timeout must be > 0 s"),
    (["--timeout", "-5"], "--timeout must be > 0 s"),
])
def test_bad_options_exit_2(tmp_path, capsys, argv, expected):
    assert main(["demo", "--out", str(tmp_path / "run"), *argv]) == 2
    out, err = capsys.readouterr()
    assert expected in err and "Traceback" not in err and out == ""
    assert not (tmp_path / "run").exists()  # nothing started, nothing written


def test_an_unknown_airframe_in_the_scenario_exits_2_before_any_process_starts(tmp_path, capsys):
    # it used to start the SITL, which refused the airframe: exit 1, "the rig did not start"
    scenario = tmp_path / "bad.toml"
    scenario.write_text('name = "bad"\nduration_s = 2.0\nseed = 1\nairframe = "no_such_frame"\n'
                        "[flight]\ntakeoff_s = 0.5\naltitude_m = 1.0\nland_s = 1.5\n")
    assert main(["demo", "--out", str(tmp_path / "run"), "--scenario", str(scenario)]) == 2
    out, err = capsys.readouterr()
    assert "unknown airframe 'no_such_frame'" in err and "Traceback" not in err and out == ""
    assert not (tmp_path / "run").exists()


def test_unwritable_out_dir_exits_2(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["demo", "--out", str(blocker / "run")]) == 2
    out, err = capsys.readouterr()
    assert "cannot write the run directory" in err and "--out" in err and out == ""


def test_verdict_line_says_what_the_exit_code_says(tmp_path):
    from ftc_service.harness.demo import DemoRun, verdict

    faults = [{"correct": True}, {"correct": True}, {"correct": False}, {"correct": True}]
    codes = {"ftc-run": 0}
    bad = DemoRun(tmp_path, {"survived": True, "wrong_isolations": 1, "faults": faults}, codes)
    assert not bad.ok
    assert verdict(bad) == "FAILED: vehicle survived, 3 of 4 isolations correct (exit code 1)"
    good = DemoRun(tmp_path, {"survived": True, "wrong_isolations": 0, "faults": faults[:2]}, codes)
    assert good.ok and verdict(good) == "OK: vehicle survived, 2 of 2 isolations correct (exit code 0)"


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_a_failed_spawn_stops_the_processes_already_started(tmp_path, monkeypatch):
    # the injectors were added to the list of processes to stop only after all of them
    # had started: a failure starting the second left the SITL's injector 1 running
    from ftc_service.harness import demo, rig

    started = []
    real_spawn = rig.spawn

    def spawn(name, argv, run_dir, env=None):
        if name == "ftc-inject-2":
            raise OSError(24, "Too many open files")
        proc = real_spawn(name, argv, run_dir, env)
        started.append(proc)
        return proc

    monkeypatch.setattr(rig, "spawn", spawn)
    with pytest.raises(OSError):
        demo.fly_lockstep("paper-iros2015", tmp_path / "run", timeout_s=30.0, log=lambda line: None)
    assert [p.name for p in started] == ["ftc-sitl", "ftc-inject-1"]
    assert all(p.poll() is not None for p in started)
