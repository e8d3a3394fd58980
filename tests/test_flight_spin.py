"""The spinning equilibrium after a whole arm is lost: against the plant's physics, the shipped table, closed loop."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.effectiveness import effectiveness_matrix
from mixers.spin import load_spin_table, parse_spin_table, required_wrench, spin_equilibrium, spin_table_json
from mixers.table import default_table
from sitl import physics as ph
from sitl.plant import Plant, PlantConfig

AF = load_airframe("coax_octo_paper")
ARMS = [(1, 2), (3, 4), (5, 6), (7, 8)]


def quat_with_up(u: np.ndarray) -> np.ndarray:
    """A body->world quaternion whose body-frame image of the world's up (0, 0, -1) is ``u``."""
    z = -u / np.linalg.norm(u)               # world down seen in the body frame
    # rotate the body z axis onto z (minimal rotation), i.e. R^T e3 = z, R = rotation taking z to e3
    axis = np.cross(z, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), float(z[2])
    if s < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis /= s
    angle = math.atan2(s, c)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


@pytest.mark.parametrize("arm", ARMS)
def test_the_equilibrium_holds_in_the_plant_s_own_equations(arm):
    """At the spin rate, tilt and thrusts found, the plant's derivative has no angular
    acceleration and the thrust along the vertical carries the weight."""
    eq = spin_equilibrium(AF, arm)
    assert eq.exists and eq.static_acai_n == pytest.approx(0.0, abs=1e-9) and eq.acai_n > 2.0
    plant = Plant(AF, PlantConfig(noise=False))
    x = plant.state_vector()
    x[2] = -20.0
    x[6:10] = quat_with_up(eq.up_body)
    x[10:13] = eq.spin_rate_rad_s * eq.up_body
    x[13:21] = np.sqrt(eq.thrusts_n / AF.thrust_coefficient)
    mot = plant.block.mot.copy()
    mot[0:8] = x[13:21]                         # commanded = actual: no motor acceleration
    for m in arm:
        mot[8 + m - 1] = 0.0                    # the arm's rotors give nothing
    out = ph.derivative_numpy(x, mot, plant.block.geo, plant.block.prm, np.zeros(3), False)
    R = ph.rotation_matrix(x[6:10])
    assert R.T @ np.array([0.0, 0.0, -1.0]) == pytest.approx(eq.up_body, abs=1e-9)
    assert out[10:13] == pytest.approx(0.0, abs=1e-3)                      # rad/s^2: a steady spin
    assert out[5] == pytest.approx(0.0, abs=0.01)                           # the weight is carried
    tilt = math.radians(eq.tilt_deg)
    assert math.hypot(out[3], out[4]) == pytest.approx(AF.body.gravity_m_s2 * math.tan(tilt), rel=1e-3)
    # the moment it needs is the one the rotors give
    B = effectiveness_matrix(AF, arm)
    assert B @ eq.thrusts_n == pytest.approx(eq.wrench, abs=1e-6)
    assert eq.thrusts_n.min() >= 0.0 and eq.thrusts_n.max() <= AF.max_thrust_n + 1e-9


def test_required_moment_is_euler_s_equation():
    u = np.array([0.3, -0.2, -math.sqrt(1 - 0.13)])
    s = 7.0
    w = s * u
    inertia = np.array(AF.body.inertia_kg_m2)
    v = required_wrench(AF, u, s, drag_nm_s_rad=(0.0, 0.0, 0.0))
    assert v[1:] == pytest.approx(np.cross(w, inertia * w))
    assert v[0] == pytest.approx(AF.weight_n / -u[2])
    # I_xx = I_yy: the moment is perpendicular to the vertical and grows with s^2
    assert v[3] == pytest.approx(0.0, abs=1e-12)
    assert required_wrench(AF, u, 2 * s, drag_nm_s_rad=(0, 0, 0))[1:3] == pytest.approx(4 * v[1:3])


def test_the_shipped_spin_table_is_what_the_search_finds():
    table = default_table(AF)
    sets = [e.failed for e in table if e.status == "equilibrium_only"]
    shipped = load_spin_table(AF, sets)
    fresh = {f: spin_equilibrium(AF, f) for f in sets[:6]}
    assert parse_spin_table(spin_table_json(AF, fresh), AF).keys() == fresh.keys()
    for f, e in fresh.items():
        assert shipped[f].exists == e.exists and shipped[f].spin_rate_rad_s == e.spin_rate_rad_s
        assert shipped[f].tilt_deg == pytest.approx(e.tilt_deg)
    # a whole arm lost: a spin exists; two opposite arms lost: none (no moment about the diagonal at all)
    assert all(shipped[a].exists for a in ARMS)
    assert not shipped[(1, 2, 5, 6)].exists and not shipped[(3, 4, 7, 8)].exists
    assert parse_spin_table(spin_table_json(AF, fresh), load_airframe("coax_octo_interference")) is None


@pytest.mark.parametrize("faults, esc_hz", [((1, 2), 100.0), ((6, 5), 0.0)])
def test_a_whole_arm_lost_at_20_m_is_a_spinning_descent(tmp_path, faults, esc_hz):
    from ftc_service.harness.simulate import run_simulation
    from ftc_service.offline.summary import read_state_csv
    from sitl.scenario import parse_scenario

    sc = parse_scenario({
        "name": "arm", "duration_s": 52.0, "seed": 2, "flight": {"takeoff_s": 1.0, "altitude_m": 20.0, "land_s": 51.0},
        "faults": [{"t_s": 16.0, "motor": faults[0], "type": "off"}, {"t_s": 19.0, "motor": faults[1], "type": "off"}],
        "sitl": {"esc_telemetry_hz": esc_hz}})
    s = run_simulation(sc, tmp_path)
    assert [f["correct"] for f in s["faults"]] == [True, True] and s["wrong_isolations"] == 0
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "spinning_descent" for e in events)
    assert s["outcome"] == "landed" and s["touchdown_speed_m_s"] <= 1.5
    st = read_state_csv(tmp_path / "state.csv")
    i = np.searchsorted(st["t_s"], 19.0)
    fault_at = np.array([st["x_m"][i], st["y_m"][i]])
    assert np.hypot(*(np.array(s["touchdown_ned_m"][:2]) - fault_at)) < 10.0
    descending = (st["t_s"] > 23.0) & (st["t_s"] < 30.0)
    assert np.abs(st["r_rad_s"][descending]).min() > 3.0           # spinning all the way down
