"""End to end over MAVLink (SITL lockstep + daemon processes on loopback): the parachute release."""

from __future__ import annotations

import pytest

from ftc_service.control.events import read_events
from ftc_service.harness.demo import fly_lockstep
from sitl.scenario import parse_scenario

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]


def test_the_daemon_releases_the_parachute_over_mavlink(tmp_path):
    sc = parse_scenario({
        "name": "parachute-e2e", "duration_s": 24.0, "flight": {"takeoff_s": 0.5, "altitude_m": 12.0, "land_s": 23.0},
        "faults": [{"t_s": 12.0, "motor": 1, "type": "off"}, {"t_s": 13.5, "motor": 3, "type": "off"},
                   {"t_s": 15.0, "motor": 2, "type": "off"}],
        "sitl": {"parachute": True}})
    run = fly_lockstep(sc, tmp_path, timeout_s=180.0, log=lambda line: None)
    s = run.summary
    assert run.exit_codes["ftc-run"] == 0 and run.exit_codes["ftc-sitl"] == 0
    assert [f["correct"] for f in s["faults"]] == [True, True, True]
    assert s["outcome"] == "landed_parachute" and not s["crashed"]
    assert 0.0 <= s["parachute_s"] - s["faults"][-1]["isolated_s"] <= 0.2
    truth = read_events(tmp_path / "truth.jsonl")
    release = [r for r in truth if r["kind"] == "parachute_release"]
    assert release[0]["source"] == "mavlink" and release[0]["accepted"]
    assert len(release) == 1        # the two retransmissions are acknowledged as such, not released again
    assert any(r["kind"] == "parachute_deployed" for r in truth)
