"""Scenario files: the shipped paper flight, schema errors, plant settings."""

from __future__ import annotations

import pytest

from sitl.errors import ScenarioError
from sitl.plant import PlantConfig
from sitl.scenario import load_scenario, parse_scenario, shipped_scenarios

BASE = {"name": "t", "duration_s": 10.0, "flight": {"takeoff_s": 1.0, "altitude_m": 1.0, "land_s": 8.0}}


def test_paper_scenario_is_the_papers_flight():
    sc = load_scenario("paper-iros2015")
    assert (sc.duration_s, sc.seed, sc.airframe) == (75.0, 1, "coax_octo_paper")
    assert (sc.flight.takeoff_s, sc.flight.altitude_m, sc.flight.land_s) == (15.0, 1.0, 68.0)
    assert [(f.t_s, f.motor, f.type) for f in sc.faults] == [
        (33.73, 6, "off"), (41.05, 2, "off"), (49.2, 4, "off"), (57.6, 8, "off")]
    assert sc.sitl.esc_telemetry_hz == 100 and sc.sitl.noise and not sc.sitl.gusts
    assert sc.plant_config() == PlantConfig()


@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_scenario_loads(name):
    sc = load_scenario(name)
    assert sc.load_airframe().name == sc.airframe
    sc.plant_config()


def test_load_by_path_and_sitl_plant_overrides(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('name = "s"\nduration_s = 5\n[flight]\ntakeoff_s = 1\naltitude_m = 2\nland_s = 4\n'
                    '[[faults]]\nt_s = 2.5\nmotor = 3\ntype = "partial"\neffectiveness = 0.4\n'
                    '[sitl]\nnoise = false\n[sitl.plant]\ngyro_noise_rad_s = 0.01\nintegration_step_s = 0.0005\n')
    sc = load_scenario(path)
    cfg = sc.plant_config()
    assert sc.faults[0].effectiveness == 0.4
    assert (cfg.noise, cfg.gyro_noise_rad_s, cfg.integration_step_s) == (False, 0.01, 0.0005)


@pytest.mark.parametrize("change, message", [
    ({"wind": 3}, "wind: unknown key"),
    ({"faults": [{"t_s": 2, "motor": 9, "type": "off"}]}, r"faults.0.motor: motor 9 must be 1\.\.8 on coax_octo_paper"),
    ({"faults": [{"t_s": 2, "motor": 13, "type": "off"}]}, "faults.0.motor"),
    ({"faults": [{"t_s": 2, "motor": 1, "type": "partial"}]}, "needs effectiveness"),
    ({"faults": [{"t_s": 2, "motor": 1, "type": "off", "effectiveness": 0.5}]}, "partial faults only"),
    ({"faults": [{"t_s": 20, "motor": 1, "type": "off"}]}, "after duration_s"),
    ({"faults": [{"t_s": 2, "motor": 1, "type": "melted"}]}, "faults.0.type"),
    ({"flight": {"takeoff_s": 5.0, "altitude_m": 1.0, "land_s": 4.0}}, "must come after"),
    ({"sitl": {"plant": {"gyro_noise": 1}}}, "gyro_noise: unknown key"),
    ({"duration_s": float("inf")}, "duration_s: .*finite number"),
    ({"sitl": {"wind_ned_m_s": [float("nan"), 0.0, 0.0]}}, "wind_ned_m_s.0: .*finite number"),
    ({"sitl": {"plant": {"gust_std_m_s": float("inf")}}}, "gust_std_m_s: .*finite number"),
    ({"faults": [{"t_s": 2, "motor": 3, "type": "off"}, {"t_s": 2, "motor": 3, "type": "ok"}]},
     "two faults on motor 3 at the same time"),
])
def test_bad_scenarios_name_the_field(change, message):
    with pytest.raises(ScenarioError, match=message):
        parse_scenario({**BASE, **change}, "test")


def test_unknown_names_and_missing_files_are_clear():
    with pytest.raises(ScenarioError, match="shipped scenarios: .*paper-iros2015"):
        load_scenario("no-such-flight")
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario("/nonexistent/x.toml")


def test_a_folder_named_like_a_shipped_scenario_does_not_hide_it(tmp_path, monkeypatch):
    # an earlier `ftc simulate --out paper-iros2015` leaves such a folder in the working directory
    (tmp_path / "paper-iros2015").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_scenario("paper-iros2015").name == "paper-iros2015"
