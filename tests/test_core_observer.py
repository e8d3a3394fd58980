"""The super-twisting observer (9)-(13) against trajectories of its own model and of a fault."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mixers.airframe import load_airframe
from mixers.effectiveness import effectiveness_matrix
from ftc_service.control.isolation import residual_signatures
from ftc_service.control.model import RotationalModel, body_rates, euler_rates
from ftc_service.control.observer import SuperTwistingObserver, wrap_pi

AF = load_airframe("coax_octo_paper")
MODEL = RotationalModel(AF)


@given(st.floats(-50.0, 50.0))
def test_wrap_pi_is_in_range_and_equal_modulo_two_pi(a):
    w = wrap_pi(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def fly(torque_true, torque_model, seconds=1.0, dt=0.005, eta0=(0.05, -0.03, 3.1), rates0=(0.0, 0.0, 0.8),
        lam=(1.0, 1.0, 1.4), alpha=(1.0, 1.0, 1.7), sub=20):
    """Integrate eq. (2) with ``torque_true(t)`` finely; run the observer fed ``torque_model(t)``."""
    obs = SuperTwistingObserver(MODEL, lam, alpha)
    eta = np.array(eta0, dtype=float)
    deta = np.array(euler_rates(eta[0], eta[1], *rates0))
    obs.reset(*eta, *rates0)
    out = []
    t = 0.0
    for _ in range(round(seconds / dt)):
        h = dt / sub
        for _ in range(sub):
            acc = MODEL.euler_accel(*eta[:2], *deta, *torque_true(t), 0.0)
            eta = eta + h * deta
            deta = deta + h * np.array(acc)
            t += h
        p, q, r = body_rates(eta[0], eta[1], *deta)
        res = obs.update(dt, eta[0], eta[1], wrap_pi(eta[2]), p, q, r, *torque_model(t - dt), 0.0)
        out.append((t, *res))
    return np.array(out)


def test_residuals_stay_near_zero_when_the_model_is_right_even_across_yaw_wrap():
    def torque(t):
        return (0.01 * math.sin(3 * t), -0.008 * math.cos(2 * t), 0.002)
    res = fly(torque, torque, seconds=2.0)
    assert np.abs(res[:, 1:4]).max() < 1e-3          # angles, yaw through +-pi included
    assert np.abs(res[:, 4:7]).max() < 0.02          # rates: discretisation chatter only


@pytest.mark.parametrize("motor", range(1, 9))
def test_a_lost_rotor_drives_the_rate_residuals_to_the_derived_signs(motor):
    B = effectiveness_matrix(AF)
    lost = B[1:, motor - 1] * AF.hover_thrust_n           # the torque the model expects but does not get
    res = fly(lambda t: (-lost[0], -lost[1], -lost[2]), lambda t: (0.0, 0.0, 0.0), seconds=0.1,
              rates0=(0.0, 0.0, 0.0), eta0=(0.0, 0.0, 0.0))
    sig = residual_signatures(AF)[:, motor - 1]
    r4, r5 = res[-1, 4], res[-1, 5]
    assert np.sign(r4) == sig[3] and np.sign(r5) == sig[4]
    assert min(abs(r4), abs(r5)) > 0.2                     # beyond the paper's 0.2 rad/s threshold by 0.1 s


def test_scaling_alpha_scales_lambda_with_its_square_root():
    obs = SuperTwistingObserver(MODEL, (1.0, 2.0, 1.4), (1.0, 4.0, 1.7))
    obs.scale_alpha(4.0, (0.0, 0.0))
    assert (obs.a1, obs.a2, obs.a3) == pytest.approx((4.0, 16.0, 6.8))
    assert (obs.l1, obs.l2, obs.l3) == pytest.approx((2.0, 4.0, 2.8))
    obs.scale_alpha(1.0)
    assert (obs.a1, obs.l1) == pytest.approx((1.0, 1.0))
