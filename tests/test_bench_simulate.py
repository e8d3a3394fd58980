"""``ftc bench simulate``: timed flights in fresh processes, this tree beside another."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

SHORT = """
name = "bench-short"
duration_s = 4.0
seed = 1
airframe = "coax_octo_paper"

[flight]
takeoff_s = 0.5
altitude_m = 1.0
land_s = 3.5

[[faults]]
t_s = 2.0
motor = 3
type = "off"

[sitl]
esc_telemetry_hz = 100
"""


@pytest.fixture()
def short_scenario(tmp_path: Path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(SHORT, encoding="utf-8")
    return path


def test_against_the_same_tree_gives_the_same_isolations(short_scenario: Path) -> None:
    from ftc_service.harness.bench_simulate import bench_simulate

    doc = bench_simulate(str(short_scenario), rounds=2, flights=1, against=ROOT)
    assert doc["this"]["flights"] == doc["against"]["flights"] == 2
    assert doc["this"]["sim_s"] == pytest.approx(4.0)
    assert doc["same_isolations"] is True
    for tree in ("this", "against"):
        s = doc[tree]
        assert s["min_wall_s"] <= s["median_wall_s"] <= s["max_wall_s"]
        assert s["realtime_factor"] == pytest.approx(4.0 / s["median_wall_s"], rel=0.05)
    assert doc["speedup_vs_against"] > 0 and doc["speedup_per_round_median"] > 0


def test_cli_refuses_a_directory_that_is_no_checkout(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "ftc_service.cli", "bench", "simulate", "--against", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "not a checkout root" in proc.stderr


def test_cli_prints_one_json_document(short_scenario: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "ftc_service.cli", "bench", "simulate", "--scenario",
                           str(short_scenario), "--rounds", "1"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["this"]["flights"] == 1 and "against" not in doc
    assert "round 1/1" in proc.stderr
