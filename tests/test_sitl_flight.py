"""Closed-loop flights of the plant: the paper's flight, step convergence, noise level, logs.

The controller here is a small PD loop written for these tests only (the project's real
flight controller lives in ftc_service): attitude and altitude hold with a
pseudo-inverse of B whose failed columns are removed once a fault is injected.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mixers.effectiveness import effectiveness_matrix
from sitl.plant import Plant, PlantConfig
from sitl.scenario import load_scenario
from sitl.truth import RunLogs, read_truth, state_columns

PERIOD = 0.005


class HoverPD:
    """Take off, hold altitude and position, land; knows failed motors 50 ms after injection."""

    def __init__(self, airframe, flight):
        self.af = airframe
        self.flight = flight
        self.failed: set[int] = set()
        self._alloc = np.linalg.pinv(effectiveness_matrix(airframe))

    def motor_failed(self, motor):
        self.failed.add(motor)
        self._alloc = np.linalg.pinv(effectiveness_matrix(self.af, self.failed))

    def altitude_ref(self, t):
        f = self.flight
        if t < f.takeoff_s:
            return -0.5, 0.0
        if t < f.land_s:
            return min(f.altitude_m, 0.5 * (t - f.takeoff_s)), 0.5 if t < f.takeoff_s + 2 * f.altitude_m else 0.0
        return max(-0.5, f.altitude_m - 0.3 * (t - f.land_s)), -0.3

    def __call__(self, s):
        af = self.af
        m, g = af.body.mass_kg, af.body.gravity_m_s2
        alt_ref, climb_ref = self.altitude_ref(s.t_s)
        if alt_ref <= 0.0:
            return np.zeros(8)
        alt, climb = -s.pos_ned_m[2], -s.vel_ned_m_s[2]
        az = 4.0 * (alt_ref - alt) + 3.0 * (climb_ref - climb)
        thrust = m * (g + az) / max(0.5, math.cos(s.roll_rad) * math.cos(s.pitch_rad))
        ax = -1.0 * s.pos_ned_m[0] - 1.5 * s.vel_ned_m_s[0]
        ay = -1.0 * s.pos_ned_m[1] - 1.5 * s.vel_ned_m_s[1]
        cy, sy = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        pitch_ref = -(cy * ax + sy * ay) / g
        roll_ref = (-sy * ax + cy * ay) / g
        inertia = np.array(af.body.inertia_kg_m2)
        err = np.array([roll_ref - s.roll_rad, pitch_ref - s.pitch_rad, -s.yaw_rad])
        rates = np.array([s.p_rad_s, s.q_rad_s, s.r_rad_s])
        torque = inertia * (np.array([36.0, 36.0, 9.0]) * err - np.array([12.0, 12.0, 6.0]) * rates)
        u = self._alloc @ np.array([thrust, *torque])
        return np.clip(u / af.max_thrust_n, 0.0, 1.0)


def fly(scenario, config=None, log_dir=None, until_s=None):
    """Fly a scenario with :class:`HoverPD`; return (plant, positions (N, 3), controller)."""
    af = scenario.load_airframe()
    plant = Plant(af, config or scenario.plant_config(), seed=scenario.seed)
    plant.schedule_scenario(scenario)
    ctrl = HoverPD(af, scenario.flight)
    pending = {}
    plant.add_listener(lambda e: pending.__setitem__(e["motor"], e["t_s"] + 0.05) if e["kind"] == "fault_injected" else None)
    logs = RunLogs(log_dir).attach(plant) if log_dir else None
    positions = []
    n = round((until_s or scenario.duration_s) / PERIOD)
    for _ in range(n):
        for motor, t_known in list(pending.items()):
            if plant.t_s >= t_known - 1e-9:
                ctrl.motor_failed(motor)
                del pending[motor]
        plant.set_command(ctrl(plant.sense()))
        plant.advance(PERIOD)
        positions.append(plant.truth.pos_ned_m)
        if logs:
            logs.sample(plant)
    if logs:
        logs.close()
    return plant, np.array(positions), ctrl


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper-iros2015")


@pytest.fixture(scope="module")
def paper_flight(paper, tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    plant, pos, ctrl = fly(paper, log_dir=out)
    return plant, pos, ctrl, out


def test_paper_flight_survives_four_failures(paper_flight):
    plant, pos, ctrl, _ = paper_flight
    assert not plant.crashed and plant.on_ground
    assert ctrl.failed == {6, 2, 4, 8}
    t = np.arange(1, len(pos) + 1) * PERIOD
    hover = (t > 20.0) & (t < 68.0)
    assert np.abs(-pos[hover, 2] - 1.0).max() < 0.5


def test_truth_log_has_each_fault_at_its_exact_time_and_the_state_csv_is_100_hz(paper_flight, paper):
    _, _, _, out = paper_flight
    records = read_truth(out / "truth.jsonl")
    faults = [r for r in records if r["kind"] == "fault_injected"]
    assert [(r["t_s"], r["motor"], r["type"], r["source"]) for r in faults] == [
        (f.t_s, f.motor, "off", "scenario") for f in paper.faults]
    assert [r["kind"] for r in records if r["kind"] in ("takeoff", "touchdown")] == ["takeoff", "touchdown"]
    lines = (out / "state.csv").read_text().splitlines()
    assert lines[0].split(",") == state_columns(8)
    times = np.array([float(line.split(",")[0]) for line in lines[1:]])
    assert times[0] == 0.0 and np.allclose(np.diff(times), 0.01)
    assert len(times) == round(paper.duration_s / 0.01) + 1


def test_halving_the_step_moves_the_paper_flight_by_less_than_a_millimetre(paper, paper_flight):
    _, pos_default, _, _ = paper_flight
    assert PlantConfig().integration_step_s == 0.001
    config = paper.plant_config().model_copy(update={"integration_step_s": 0.0005})
    _, pos_half, _ = fly(paper, config)
    diff = np.linalg.norm(pos_half - pos_default, axis=1).max()
    assert diff < 1e-3
    # the step does matter (the comparison is not vacuous): 5x coarser moves it more
    config = paper.plant_config().model_copy(update={"integration_step_s": 0.005})
    _, pos_coarse, _ = fly(paper, config)
    assert 0.0 < 2 * diff < np.linalg.norm(pos_coarse - pos_default, axis=1).max()


def test_two_runs_with_one_seed_give_identical_state_logs(paper, tmp_path):
    fly(paper, log_dir=tmp_path / "a", until_s=20.0)
    fly(paper, log_dir=tmp_path / "b", until_s=20.0)
    other = paper.model_copy(update={"seed": 2})
    fly(other, log_dir=tmp_path / "c", until_s=20.0)
    a, b, c = ((tmp_path / d / "state.csv").read_bytes() for d in "abc")
    assert a == b and a != c


def test_fault_free_hover_rate_noise_matches_the_paper(paper):
    """The paper's nominal flight had roll/pitch rate residuals up to 0.12 rad/s."""
    nominal = paper.model_copy(update={"faults": ()})
    af = nominal.load_airframe()
    plant = Plant(af, nominal.plant_config(), seed=3)
    ctrl = HoverPD(af, nominal.flight)
    residual = []
    for _ in range(round(40.0 / PERIOD)):
        s = plant.sense()
        if s.t_s > 20.0:
            residual.append(np.array([s.p_rad_s, s.q_rad_s]) - plant.truth.rates_rad_s[:2])
        plant.set_command(ctrl(s))
        plant.advance(PERIOD)
    residual = np.abs(np.array(residual))
    assert 0.08 < residual.max() < 0.16
    assert residual.std() == pytest.approx(0.028 * math.sqrt(1 - 2 / math.pi), rel=0.1)


def test_gusts_push_the_vehicle_and_are_seeded(paper):
    windy = paper.model_copy(update={"faults": (), "sitl": paper.sitl.model_copy(update={"gusts": True})})
    calm = paper.model_copy(update={"faults": ()})
    _, pos_w1, _ = fly(windy, until_s=25.0)
    _, pos_w2, _ = fly(windy, until_s=25.0)
    _, pos_c, _ = fly(calm, until_s=25.0)
    assert np.array_equal(pos_w1, pos_w2)
    drift = lambda p: np.abs(p[-1000:, :2]).max()  # noqa: E731
    assert drift(pos_w1) > 3 * drift(pos_c)
