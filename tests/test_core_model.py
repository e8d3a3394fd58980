"""The observer's model: equation (2) in Euler coordinates, the actuator model, the sign table."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mixers.airframe import load_airframe
from mixers.effectiveness import effectiveness_matrix
from ftc_service.control.isolation import arms, residual_signatures
from ftc_service.control.model import ActuatorModel, RotationalModel, body_rates, euler_rates

AF = load_airframe("coax_octo_paper")
AF_INT = load_airframe("coax_octo_interference")

# Table I of the paper (rows r1..r6, columns f1..f8): the signs of B's rows.
TABLE_I = np.array([
    [-1, -1, -1, -1, +1, +1, +1, +1],
    [-1, -1, +1, +1, +1, +1, -1, -1],
    [-1, +1, +1, -1, -1, +1, +1, -1],
] * 2)

angle = st.floats(-0.6, 0.6)
rate = st.floats(-3.0, 3.0)


def test_sign_table_is_table_i_with_the_residual_sign_flip():
    # r = x - x_hat: a thrust loss makes the measurement fall short of the model
    assert np.array_equal(residual_signatures(AF), -TABLE_I)
    assert np.array_equal(residual_signatures(AF_INT), -TABLE_I)


def test_each_arm_has_a_distinct_roll_pitch_signature_and_pairs_differ_only_in_yaw():
    sig = residual_signatures(AF)
    seen = set()
    for pair, (a, b) in arms(AF).items():
        assert np.array_equal(sig[[0, 1, 3, 4], a - 1], sig[[0, 1, 3, 4], b - 1])
        assert sig[5, a - 1] == -sig[5, b - 1]
        seen.add((sig[3, a - 1], sig[4, a - 1]))
    assert len(seen) == 4


@given(angle, angle, rate, rate, rate)
def test_euler_and_body_rates_are_inverse(phi, theta, p, q, r):
    d = euler_rates(phi, theta, p, q, r)
    assert np.allclose(body_rates(phi, theta, *d), (p, q, r), atol=1e-9)


@settings(max_examples=60)
@given(angle, angle, rate, rate, rate, st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.05, 0.05),
       st.floats(-800, 800))
def test_euler_accel_matches_a_numerical_derivative_of_the_kinematics(phi, theta, p, q, r, tx, ty, tz, omr):
    """eta'' from euler_accel equals d/dt of W(eta) w integrated with (2), by finite differences."""
    m = RotationalModel(AF)
    dphi, dtheta, dpsi = euler_rates(phi, theta, p, q, r)
    got = m.euler_accel(phi, theta, dphi, dtheta, dpsi, tx, ty, tz, omr)
    h = 1e-6
    pd, qd, rd = m.body_accel(p, q, r, tx, ty, tz, omr)
    e1 = euler_rates(phi + h * dphi, theta + h * dtheta, p + h * pd, q + h * qd, r + h * rd)
    e0 = euler_rates(phi - h * dphi, theta - h * dtheta, p - h * pd, q - h * qd, r - h * rd)
    num = [(a - b) / (2 * h) for a, b in zip(e1, e0)]
    assert np.allclose(got, num, rtol=1e-5, atol=1e-5)


def test_body_accel_is_equation_2_with_the_paper_constants():
    m = RotationalModel(AF)
    ixx, iyy, izz = AF.body.inertia_kg_m2
    jr = AF.rotor.inertia_kg_m2
    p, q, r, om = 0.3, -0.2, 1.1, 250.0
    got = m.body_accel(p, q, r, 0.01, -0.02, 0.003, om)
    # the Jr terms with the momentum-conserving sign (opposite to eq. (2) as printed)
    assert got[0] == pytest.approx((iyy - izz) / ixx * q * r + jr / ixx * q * om + 0.01 / ixx)
    assert got[1] == pytest.approx((izz - ixx) / iyy * p * r - jr / iyy * p * om - 0.02 / iyy)
    assert got[2] == pytest.approx((ixx - iyy) / izz * p * q + 0.003 / izz)


def test_body_accel_matches_the_plant_s_rigid_body():
    """A second, independent implementation: the SITL's derivative (drag off, rotors steady)."""
    from sitl.plant import Plant, PlantConfig

    af = AF.model_copy(update={"body": AF.body.model_copy(update={"drag_angular_nm_s_rad": (0.0, 0.0, 0.0)})})
    spin = np.array([mo.spin for mo in af.motors])
    omega = np.where(spin > 0, 1.15, 0.9) * af.hover_speed_rad_s * np.linspace(0.95, 1.05, 8)
    plant = Plant(af, PlantConfig(noise=False))
    plant.set_command(af.thrust_coefficient * omega**2 / af.max_thrust_n)
    plant.place([0.0, 0.0, -10.0], rates_rad_s=(0.4, -0.3, 0.7), omega_rad_s=omega)
    tau = effectiveness_matrix(af) @ (af.thrust_coefficient * omega**2)
    got = RotationalModel(af).body_accel(0.4, -0.3, 0.7, tau[1], tau[2], tau[3], float(spin @ omega))
    assert np.allclose(got, plant.derivative()[10:13], rtol=1e-9, atol=1e-12)


def test_actuator_model_holds_the_hover_wrench_and_follows_the_motor_lag_exactly():
    act = ActuatorModel(AF)
    c_hover = AF.hover_thrust_n / AF.max_thrust_n
    controls = np.full(8, c_hover)
    act.reset(np.zeros(8))
    tau = AF.rotor.time_constant_s
    act.advance(tau, controls)
    # first-order lag: after one time constant the speed covers 1 - 1/e of the step
    assert act.omega_rad_s == pytest.approx(np.full(8, AF.hover_speed_rad_s * (1 - math.exp(-1))), rel=1e-9)
    for _ in range(200):
        w = act.advance(0.005, controls)
    assert w[0] == pytest.approx(AF.weight_n, rel=1e-6)
    assert np.allclose(w[1:], 0.0, atol=1e-9)


def test_actuator_model_wrench_is_b_times_thrust_for_a_failed_set():
    act = ActuatorModel(AF, failed=(6,), reaction_torque=False)
    rng = np.random.default_rng(3)
    c = rng.uniform(0.2, 0.8, 8)
    c[5] = 0.0
    act.reset(act.commanded_speed(c))
    w = act.advance(0.005, c)
    thrust = c * AF.max_thrust_n
    assert np.allclose(w, effectiveness_matrix(AF, (6,)) @ thrust, rtol=1e-9)


def test_coasting_rotor_thrust_and_partner_efficiency_come_from_measured_speed():
    """Interference airframe: a cut rotor still spinning keeps its partner at efficiency_both."""
    act = ActuatorModel(AF_INT, failed=(6,), reaction_torque=False)
    c = np.full(8, 0.4)
    c[5] = 0.0
    act.reset(act.commanded_speed(c))
    spinning = act.commanded_speed(np.full(8, 0.4))
    act.observe_speeds(spinning)                       # motor 6 still measured at speed
    w = act.advance(0.005, c)
    t = 0.4 * AF_INT.max_thrust_n
    both = AF_INT.coaxial.efficiency_both
    assert w[0] == pytest.approx(8 * t * both, rel=1e-9)
    act.observe_speeds(np.where(np.arange(8) == 5, 0.0, spinning))   # now it has stopped
    w = act.advance(0.005, c)
    single = AF_INT.coaxial.efficiency_single
    assert w[0] == pytest.approx(6 * t * both + t * single, rel=1e-9)


def test_an_assumed_efficiency_overrides_the_partner_rule_until_cleared():
    """While it is unknown whether cut motor 6 still coasts, motor 5 can be modelled at a fixed efficiency."""
    act = ActuatorModel(AF_INT, failed=(6,), reaction_torque=False)
    c = np.full(8, 0.4)
    c[5] = 0.0
    act.reset(act.commanded_speed(c))
    t = 0.4 * AF_INT.max_thrust_n
    both, single = AF_INT.coaxial.efficiency_both, AF_INT.coaxial.efficiency_single
    mid = 0.5 * (both + single)
    act.assume_efficiency(5, mid)
    w = act.advance(0.005, c)
    assert w[0] == pytest.approx(6 * t * both + t * mid, rel=1e-9)
    act.assume_efficiency(5, None)
    w = act.advance(0.005, c)
    assert w[0] == pytest.approx(6 * t * both + t * single, rel=1e-9)
