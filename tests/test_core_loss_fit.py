"""The loss-hypothesis fit against a rigid body whose rotors are known (pure, no plant)."""

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.effectiveness import effectiveness_matrix
from ftc_service.control.loss_fit import LossFit, LossFitConfig

DT = 0.005


def fly(af, lost, *, stuck_excess_n=None, steps=200, seed=1, fit=None, known=()):
    """A rigid body at hover, rotors ``lost`` stop at t = 0.1 s (or one rotor gives
    ``stuck_excess_n`` = (motor, N) more than commanded, growing). The fit is fed what the
    core would give it: measured rates and vertical speed (noisy), the model's acceleration
    for the commanded thrusts with the rotors ``known`` failed (the others equal, every
    rotor healthy by default). Returns (fit, verdicts)."""
    rng = np.random.default_rng(seed)
    inertia = np.asarray(af.body.inertia_kg_m2)
    m, g = af.body.mass_kg, af.body.gravity_m_s2
    b0 = effectiveness_matrix(af, known)
    fit = fit or LossFit(af, LossFitConfig(), DT)
    if known:
        fit.set_failed(tuple(known))
    thrust = np.full(8, af.weight_n / ((8 - len(known)) * af.coaxial.efficiency_both))
    thrust[[k - 1 for k in known]] = 0.0
    w = np.zeros(3)
    vz = 0.0
    out = []
    for k in range(steps):
        t = k * DT
        cmd = thrust.copy()
        exc = fit.excitation(t)
        if exc is not None:
            cmd[[i - 1 for i in exc[0]]] += exc[1]
        true = cmd.copy()
        b_true = b0
        if t >= 0.1:
            b_true = effectiveness_matrix(af, (*known, *lost))
            if stuck_excess_n is not None:
                mot, rate = stuck_excess_n
                true[mot - 1] += rate * (t - 0.1)
        wrench_true = b_true @ true
        w = w + DT * wrench_true[1:4] / inertia
        vz += DT * (g - wrench_true[0] / m)
        accel_model = (b0 @ cmd)[1:4] / inertia
        meas = w + rng.normal(0, 0.02, 3)
        v_meas = vz + rng.normal(0, 0.005) if k % 4 == 0 else None
        v = fit.update(t, DT, meas, accel_model, cmd, v_meas, 1.0, trigger=False)
        if v is not None:
            out.append((round(t, 3), v))
            if v.kind == "isolated":
                break
    return fit, out


@pytest.mark.parametrize("lost", [(1, 3), (2, 4), (1, 6), (4, 7), (2, 6)])
def test_coinciding_and_cancelling_pairs_are_told_apart_by_excitation(lost):
    af = load_airframe("coax_octo_paper")
    _, verdicts = fly(af, lost)
    kinds = [v.kind for _, v in verdicts]
    assert "excite" in kinds                       # the residuals alone cannot decide these
    isolated = [v for _, v in verdicts if v.kind == "isolated"]
    assert isolated and isolated[0].motors == lost
    # the excited rotors are bounded: at most three at once, never twice in a window
    excited = [m for _, v in verdicts if v.kind == "excite" for m in v.motors]
    assert len(excited) == len(set(excited)) and all(len(v.motors) <= 3 for _, v in verdicts if v.kind == "excite")


def test_a_distinct_pair_is_decided_within_015_s():
    """{1, 4} is controllable and unique on the interference airframe; its pattern differs
    from {1, 3}'s in yaw only, which the fit weighs little, so one excitation may help."""
    af = load_airframe("coax_octo_interference")
    _, verdicts = fly(af, (1, 4))
    t, v = verdicts[-1]
    assert v.kind == "isolated" and v.motors == (1, 4) and t <= 0.1 + 0.15


def test_fault_free_hover_decides_nothing():
    af = load_airframe("coax_octo_paper")
    _, verdicts = fly(af, (), steps=600)
    assert verdicts == []


def test_a_single_loss_is_left_to_the_sign_table_and_scaled_as_a_whole_loss():
    af = load_airframe("coax_octo_paper")
    fit = LossFit(af, LossFitConfig(), DT)
    # the check window opens at the detection, after the fault, as the sign table opens it
    _, verdicts = fly(af, (6,), steps=20, fit=fit)
    assert verdicts == []
    fit2, _ = _with_trigger(af, (6,), None)
    scale = fit2.loss_scale(6)
    assert scale is not None and 0.8 < scale < 1.2


def test_a_stuck_rotor_does_not_look_like_a_whole_loss():
    """A rotor giving more than commanded (stuck while the command falls) has the torque
    pattern of a loss on the opposite arm; the fitted scale of that loss stays small."""
    af = load_airframe("coax_octo_paper")
    fit, _ = _with_trigger(af, (), (1, 20.0))
    scale = fit.loss_scale(6)
    assert scale is not None and scale < LossFitConfig().stuck_scale_min


def _with_trigger(af, lost, stuck, delay_s=0.03, after=5):
    """Fly until ``after`` periods after the trigger, the check window's trigger rising
    ``delay_s`` after the fault (in the closed loop the sign table detects a cut rotor
    0.045-0.05 s after it stops; the window reaches ``check_lookback_samples`` back)."""
    fit = LossFit(af, LossFitConfig(), DT)
    orig = fit.update
    t_trigger = 0.1 + delay_s - 1e-9

    def update(t, *a, **k):
        k["trigger"] = t >= t_trigger
        return orig(t, *a, **k)

    fit.update = update
    fly(af, lost, stuck_excess_n=stuck, steps=round((0.1 + delay_s) / DT) + after + 1, fit=fit)
    return fit, None


def test_the_check_is_ready_when_the_detection_comes():
    """The check window reaches back ``check_lookback_samples`` periods: the scale of a
    whole loss is there in the period the sign table detects (it waited four periods for
    it before, 20 ms of every observer-only isolation)."""
    af = load_airframe("coax_octo_paper")
    fit, _ = _with_trigger(af, (6,), None, after=0)
    assert LossFitConfig().check_lookback_samples >= LossFitConfig().stuck_check_samples
    scale = fit.loss_scale(6)
    assert scale is not None and 0.8 < scale < 1.2


def test_pairs_that_only_an_excitation_tells_apart_are_twins():
    """{1, 4} leaves a yaw_sacrificed set on the paper airframe; its thrust, roll and pitch
    are those of {1, 3}, {2, 3} and {2, 4}. {1, 3} and {2, 4} (both controllable) have the
    same yaw as well (one rotor of each spin): twins too, as are the four cancelling
    pairs (one rotor of each of two opposite arms, of opposite spins: only the vertical
    shows) and the two of a coinciding class. Where their data differ at all, it is
    through the commands, which follow the noise the controller reacts to."""
    af = load_airframe("coax_octo_paper")
    yaw_free = {(1, 4), (2, 3), (1, 8), (2, 7), (3, 6), (4, 5), (5, 8), (6, 7)}
    fit = LossFit(af, LossFitConfig(), DT, yaw_free=lambda failed: failed in yaw_free)
    twins = {h: {fit.hypotheses[j] for j in fit._twins[i]} for i, h in enumerate(fit.hypotheses)}
    assert twins[(1, 4)] == {(1, 3), (2, 3), (2, 4)}
    assert twins[(1, 3)] == {(1, 4), (2, 3), (2, 4)}
    assert twins[(1, 6)] == {(2, 5), (3, 8), (4, 7)}
    assert twins[(1, 5)] == {(4, 8)} and twins[(1, 2)] == set() and twins[(1,)] == set()
    fit._excited = [1]                      # rotor 1 answered or not: {1, x} and {2, x} are told apart
    assert {fit.hypotheses[j] for j in fit._unresolved_twins(fit.hypotheses.index((1, 4)))} == {(1, 3)}


def test_with_every_rotor_failed_the_fit_stays_quiet():
    """No hypothesis but 'no loss' is left: the fit must not fail (it did, in a control step)."""
    af = load_airframe("coax_octo_paper")
    for failed in [tuple(range(1, 9)), tuple(range(1, 8))]:
        fit = LossFit(af, LossFitConfig(), DT)
        fit.set_failed(failed)
        for k in range(40):
            rates = np.array([0.5 * k * DT, 0.0, 0.0])      # spinning up: a window opens
            assert fit.update(k * DT, DT, rates, np.zeros(3), np.zeros(8), 0.1 * k if k % 4 == 0 else None,
                              1.0, trigger=True) is None


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_partner_of_a_failed_rotor_is_decided_on_its_signature_within_005_s(seed):
    # the arm's second rotor, outside the sign table (its hold-off) and without a vertical
    # sample to wait for; 0.035-0.04 s before the fit discounted the noise of its window's
    # zero (counted once per row, it was evidence), 0.045-0.05 s since
    af = load_airframe("coax_octo_paper")
    _, verdicts = fly(af, (2,), seed=seed, known=(1,))
    assert [v.motors for _, v in verdicts if v.kind == "isolated"] == [(2,)]
    t, v = verdicts[-1]
    assert v.extra["rule"] == "partner" and 0.1 < t <= 0.15
    assert 0.75 <= v.extra["scale"] <= 1.33


@pytest.mark.parametrize("lost", [(), (5,), (6,), (3,)])
def test_the_partner_rule_names_no_healthy_partner(lost):
    # no loss, or a single loss elsewhere (left to the sign table): the partner rule names nothing
    af = load_airframe("coax_octo_paper")
    _, verdicts = fly(af, lost, known=(1,))
    assert not [v for _, v in verdicts if v.kind == "isolated" and 2 in v.motors]
