"""ArduCopter SITL in the loop, on octo-ftc's plant (docs/ardupilot.md, "ArduPilot in the loop").

Real processes on loopback: ``ftc sitl --ardupilot-json``, a real ``arducopter`` running
octo-ftc's exported Lua mixer (FRAME_CLASS 17), ``ftc run --backend ardupilot`` switching
it, and the rig's ground station. Verdicts come from the plant's truth. The binary is the
user's (``OCTO_FTC_ARDUPILOT_SITL``); without it every test here is skipped, saying so.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ftc_service.harness.ardupilot.flight import FlightSpec, fly
from ftc_service.harness.ardupilot.launch import ENV_VAR

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.timeout(420),
    pytest.mark.skipif(not os.environ.get(ENV_VAR), reason=f"needs an ArduCopter SITL binary: set {ENV_VAR} "
                       "(built with ArduPilot's ./waf configure --board sitl && ./waf copter)"),
]


def _flown(summary: dict) -> dict:
    assert summary["error"] is None, summary["error"]
    assert summary["outcome"] == "landed", summary.get("crash")
    return summary


def test_nominal_hover_at_5_m(tmp_path: Path) -> None:
    summary = _flown(fly(FlightSpec(mixer="octo", motors=(), settle_s=10.0, after_s=0.0, instance=7), tmp_path))
    assert summary["faults"] == [] and summary["false_alarms"] == 0
    assert summary["ftc_mix_before_landing"] == 0.0  # the nominal factors, as FRAME_CLASS 4's


def test_paper_sequence_with_octo_ftc_switching(tmp_path: Path) -> None:
    summary = _flown(fly(FlightSpec(mixer="octo", motors=(6, 2, 4, 8), instance=8), tmp_path))
    assert [f["isolated_motor"] for f in summary["faults"]] == [6, 2, 4, 8]
    assert all(f["correct"] for f in summary["faults"]) and summary["wrong_isolations"] == 0
    # ArduPilot motors 5, 7, 6, 8 drive airframe motors 6, 2, 4, 8 (coax_octo_paper)
    assert summary["ftc_mix_before_landing"] == float(0x10 | 0x40 | 0x20 | 0x80)
    for window in summary["windows"]:
        assert window["peak_tilt_deg"] < 10.0 and window["altitude_loss_m"] < 0.3


def test_kill_9_of_the_daemon_after_the_second_failure(tmp_path: Path) -> None:
    spec = FlightSpec(mixer="octo", motors=(6, 2), kill_daemon_after=2, after_s=10.0, instance=9)
    summary = _flown(fly(spec, tmp_path))
    assert all(f["correct"] for f in summary["faults"])
    assert summary["exit_codes"]["daemon"] == -9
    # ArduPilot flew on, and landed, on the last mixer the daemon switched
    assert summary["ftc_mix_before_landing"] == float(0x10 | 0x40)
