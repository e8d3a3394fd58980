"""Airframe files, the effectiveness matrix against equation (6), fault-set parsing."""

from __future__ import annotations

import re
from importlib import resources

import numpy as np
import pytest

from mixers.airframe import load_airframe, shipped_airframes
from mixers.effectiveness import coaxial_efficiency, effectiveness_matrix, hover_wrench
from mixers.errors import AirframeError, FaultSetError
from mixers.faultset import all_fault_sets, fault_set_key, parse_fault_set

PAPER_TOML = (resources.files("mixers") / "airframes" / "coax_octo_paper.toml").read_text()

# Equation (6), motors 1..8: u_f = F12+F34+F56+F78; tau_phi = (F78+F56-F34-F12) L;
# tau_theta = (F34+F56-F78-F12) L; tau_psi = (tau2+tau3+tau6+tau7) - (tau1+tau4+tau5+tau8).
ROLL_SIGN = [-1, -1, -1, -1, +1, +1, +1, +1]
PITCH_SIGN = [-1, -1, +1, +1, +1, +1, -1, -1]
YAW_SIGN = [-1, +1, +1, -1, -1, +1, +1, -1]


def _write(tmp_path, text: str):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


def test_shipped_airframes_load_with_table_v_values():
    assert shipped_airframes() == ["coax_octo_interference", "coax_octo_paper", "coax_x8_ardupilot",
                                   "flat_octo_x", "hexa_ppnnpn", "hexa_x_pnpnpn", "quad_x"]
    af = load_airframe("coax_octo_paper")
    assert (af.body.mass_kg, af.body.arm_length_m) == (1.6, 0.23)
    assert (af.rotor.kf_n_s2, af.rotor.kt_nm_s2) == (3e-5, 7e-7)
    assert af.body.inertia_kg_m2 == (0.042, 0.042, 0.075)
    assert af.hover_thrust_n == pytest.approx(1.6 * 9.81 / 8)
    assert af.max_thrust_n == pytest.approx(2.5 * af.hover_thrust_n)
    inter = load_airframe("coax_octo_interference")
    assert (inter.coaxial.efficiency_both, inter.coaxial.efficiency_single) == (0.85, 1.0)


def test_airframe_by_path_equals_by_name(tmp_path):
    path = _write(tmp_path, PAPER_TOML)
    assert load_airframe(path).content_hash == load_airframe("coax_octo_paper").content_hash
    assert load_airframe(str(path)) == load_airframe("coax_octo_paper")


@pytest.mark.parametrize("edit, field, problem", [
    (lambda t: t.replace("mass_kg = 1.6", "mass_kg = -1.6"), "body.mass_kg", "greater than 0"),
    (lambda t: t[: t.rindex("[[motors]]")], "motors", "pair 4 has 1 motors, needs 2"),
    (lambda t: t.replace("number = 2\n", "number = 9\n"), "motors", "[2] missing (need 1-8, got [9] beyond)"),
    (lambda t: t.replace("number = 8", "number = 7"), "motors", "[7] repeated"),
    (lambda t: t.replace("[body]\n", "[body]\ncolour = 'red'\n"), "body.colour", "unknown key"),
    (lambda t: t.replace("spin = -1", "spin = 2", 1), "motors.0.spin", "spin must be +1 or -1"),
    (lambda t: t.replace("spin = -1", "spin = 0", 1), "motors.0.spin", "spin must be +1 or -1"),
    (lambda t: "wheels = 4\n" + t, "wheels", "unknown key"),
    (lambda t: t.replace("number = 8\npair = 4", "number = 8\npair = 3"), "motors", "pair 3 has 3 motors"),
    (lambda t: t.replace("spin = 1\nupper = true", "spin = -1\nupper = true", 1), "motors",
     "pair 1 needs rotors of opposite spin"),
    (lambda t: t.replace("spin = 1\nupper = true", "spin = 1\nupper = false", 1), "motors",
     "pair 1 needs one upper and one lower"),
    (lambda t: t.replace("arm_angle_deg = 135.0\nspin = 1", "arm_angle_deg = 130.0\nspin = 1"), "motors",
     "pair 1 rotors must share one arm_angle_deg"),
    (lambda t: t.replace("number = 3", "number = 13"), "motors", "[3] missing (need 1-8, got [13] beyond)"),
    (lambda t: t.replace("number = 3", "number = 0"), "motors.2.number", "greater than or equal to 1"),
    (lambda t: t.replace("min_thrust_ratio = 0.0", "min_thrust_ratio = 3.0"), "rotor.min_thrust_ratio",
     "must be below max_thrust_ratio (2.5)"),
    (lambda t: t.replace("max_thrust_ratio = 2.5", "max_thrust_ratio = 0.9"), "rotor.max_thrust_ratio",
     "greater than 1"),
    (lambda t: t.replace("kf_n_s2 = 3.0e-5", 'kf_n_s2 = "fast"'), "rotor.kf_n_s2", "valid number"),
    (lambda t: t.replace("efficiency_both = 1.0", "efficiency_both = 1.2"), "coaxial.efficiency_both",
     "less than or equal to 1"),
    (lambda t: t.replace("mass_kg = 1.6", "mass_kg = inf"), "body.mass_kg", "finite number"),
    (lambda t: t.replace("kf_n_s2 = 3.0e-5", "kf_n_s2 = inf"), "rotor.kf_n_s2", "finite number"),
    (lambda t: t.replace("max_thrust_ratio = 2.5", "max_thrust_ratio = inf"), "rotor.max_thrust_ratio",
     "finite number"),
])
def test_bad_airframe_file_names_the_field(tmp_path, edit, field, problem):
    with pytest.raises(AirframeError) as exc:
        load_airframe(_write(tmp_path, edit(PAPER_TOML)))
    msg = str(exc.value)
    assert re.search(rf"^\s+{re.escape(field)}: .*{re.escape(problem)}", msg, re.M), msg


def test_unknown_name_and_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(AirframeError, match="unknown airframe 'nope'.*coax_octo_paper"):
        load_airframe("nope")
    with pytest.raises(AirframeError, match="not found"):
        load_airframe(tmp_path / "missing.toml")
    with pytest.raises(AirframeError, match="not valid TOML"):
        load_airframe(_write(tmp_path, "name = \n"))


@pytest.mark.parametrize("name", ["coax_octo_paper", "coax_octo_interference"])
def test_each_column_of_B_follows_equation_6(name):
    af = load_airframe(name)
    B = effectiveness_matrix(af)
    L = 0.23 * np.sqrt(2) / 2
    k = 7e-7 / 3e-5
    sigma = af.coaxial.efficiency_both
    for i in range(8):
        # one newton of isolated thrust on motor i alone, through equation (6)
        expected = [sigma, ROLL_SIGN[i] * sigma * L, PITCH_SIGN[i] * sigma * L, YAW_SIGN[i] * k]
        np.testing.assert_allclose(B[:, i], expected, rtol=1e-12, err_msg=f"motor {i + 1}")


def test_coaxial_efficiency_depends_on_the_partner():
    af = load_airframe("coax_octo_interference")
    np.testing.assert_array_equal(coaxial_efficiency(af), [0.85] * 8)
    sigma = coaxial_efficiency(af, {1, 4})
    np.testing.assert_array_equal(sigma, [0, 1.0, 1.0, 0, 0.85, 0.85, 0.85, 0.85])
    B = effectiveness_matrix(af, {1, 4})
    assert not B[:, 0].any() and not B[:, 3].any()
    assert B[0, 1] == 1.0 and B[1, 1] == pytest.approx(-0.23 * np.sqrt(2) / 2)
    # with all eight spinning at the nominal hover thrust the vehicle hovers
    np.testing.assert_allclose(effectiveness_matrix(af) @ np.full(8, af.hover_thrust_n),
                               hover_wrench(af), atol=1e-12)


def test_parse_fault_set():
    assert parse_fault_set("1,3,5", 8) == {1, 3, 5}
    assert parse_fault_set(" 6 & 2 ", 8) == {2, 6}
    assert parse_fault_set("none", 8) == frozenset() == parse_fault_set("", 8)
    for bad in ("1,9", "0,1", "1,1", "a", "1;2", "-1", "1,\u00b2", "\u0663"):  # superscript 2, Arabic 3
        with pytest.raises(FaultSetError):
            parse_fault_set(bad, 8)
    assert fault_set_key({5, 1, 3}) == "1,3,5"
    assert len(all_fault_sets(4, 8)) == 163 and len(all_fault_sets(7, 8)) == 255


def test_a_folder_named_like_a_shipped_airframe_does_not_hide_it(tmp_path, monkeypatch):
    (tmp_path / "coax_octo_paper").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_airframe("coax_octo_paper").name == "coax_octo_paper"
