"""Physics of the SITL plant against known answers (equations (1)-(8), analytic motions)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mixers.airframe import load_airframe
from mixers.effectiveness import effectiveness_matrix
from sitl import physics as ph
from sitl.plant import Plant, PlantConfig

QUIET = PlantConfig(noise=False)


def _airframe(name="coax_octo_paper", **body):
    af = load_airframe(name)
    if body:
        af = af.model_copy(update={"body": af.body.model_copy(update=body)})
    return af


def _cmd(af, omega):
    """The normalised command whose steady speed is ``omega`` (rad/s)."""
    return af.thrust_coefficient * np.asarray(omega, dtype=float) ** 2 / af.max_thrust_n


def _hovering(af, config=QUIET, seed=1):
    plant = Plant(af, config, seed=seed)
    plant.place([0.0, 0.0, -10.0], omega_rad_s=[af.hover_speed_rad_s] * 8)
    plant.set_command(_cmd(af, [af.hover_speed_rad_s] * 8))
    return plant


def test_starts_resting_on_the_ground_and_stays_there_without_thrust():
    plant = Plant("coax_octo_paper", QUIET)
    assert plant.on_ground and plant.t_s == 0.0
    plant.set_command(np.full(8, 0.4))  # exactly hover thrust: not enough to lift off
    for _ in range(200):
        plant.advance(0.005)
    s = plant.truth
    assert s.pos_ned_m[2] == 0.0 and plant.on_ground and not plant.crashed
    assert plant.sense().accel_body_m_s2 == pytest.approx([0.0, 0.0, -9.81])


def test_lifts_off_when_thrust_exceeds_weight():
    plant = Plant("coax_octo_paper", QUIET)
    events = []
    plant.add_listener(events.append)
    plant.set_command(np.full(8, 0.5))
    for _ in range(200):
        plant.advance(0.005)
    assert not plant.on_ground and plant.truth.pos_ned_m[2] < -0.1
    assert [e["kind"] for e in events] == ["takeoff"]


@pytest.mark.parametrize("name", ["coax_octo_paper", "coax_octo_interference"])
def test_hover_equilibrium_open_loop(name):
    af = load_airframe(name)
    plant = _hovering(af)
    for _ in range(200):
        plant.advance(0.005)
    s = plant.truth
    assert plant.t_s == 1.0
    assert np.abs(s.pos_ned_m - [0, 0, -10]).max() < 1e-9
    assert np.abs(s.rates_rad_s).max() < 1e-12
    assert s.thrust_n.sum() == pytest.approx(af.weight_n, rel=1e-12)


@pytest.mark.parametrize("name", ["coax_octo_paper", "coax_octo_interference"])
@pytest.mark.parametrize("motor", range(1, 9))
def test_each_motor_moments_equal_the_column_of_B(name, motor):
    """A thrust increment dT on one rotor gives I dw/dt = B[1:, i] dT and m dv/dt = -B[0, i] dT."""
    af = load_airframe(name)
    plant = _hovering(af)
    base = plant.derivative()
    omega = np.full(8, af.hover_speed_rad_s)
    omega[motor - 1] *= 1.1
    plant.place([0.0, 0.0, -10.0], omega_rad_s=omega)
    plant.set_command(_cmd(af, omega))  # steady speed: no reaction torque
    d = plant.derivative() - base
    d_thrust = af.thrust_coefficient * (omega[motor - 1] ** 2 - af.hover_speed_rad_s ** 2)
    inertia = np.array(af.body.inertia_kg_m2)
    column = effectiveness_matrix(af)[:, motor - 1]
    assert d[10:13] * inertia == pytest.approx(column[1:] * d_thrust, rel=1e-9, abs=1e-12)
    assert -d[5] * af.body.mass_kg == pytest.approx(column[0] * d_thrust, rel=1e-9)
    assert np.sign(d[10:13]).tolist() == np.sign(column[1:]).tolist()


@pytest.mark.parametrize("drag", [0.0, 0.15])
def test_free_fall_with_motors_off(drag):
    af = _airframe(drag_linear_n_s_m=(0.1, 0.1, drag))
    plant = Plant(af, QUIET)
    plant.place([0.0, 0.0, -100.0])
    for _ in range(200):
        plant.advance(0.005)
    m, g, t = af.body.mass_kg, af.body.gravity_m_s2, 1.0
    if drag == 0.0:
        v, dz = g * t, 0.5 * g * t * t
    else:
        k = drag / m
        v = g / k * (1 - math.exp(-k * t))
        dz = g / k * (t - (1 - math.exp(-k * t)) / k)
    s = plant.truth
    assert s.vel_ned_m_s[2] == pytest.approx(v, abs=1e-9)
    assert s.pos_ned_m[2] == pytest.approx(-100.0 + dz, abs=1e-9)


def test_yaw_spin_up_matches_yaw_torque_over_izz():
    af = _airframe(drag_angular_nm_s_rad=(0.0, 0.0, 0.0))
    spin = np.array([m.spin for m in af.motors])
    w = af.hover_speed_rad_s
    omega = np.where(spin > 0, 1.1 * w, 0.9 * w)
    plant = Plant(af, QUIET)
    plant.place([0.0, 0.0, -50.0], omega_rad_s=omega)
    plant.set_command(_cmd(af, omega))
    for _ in range(100):
        plant.advance(0.005)
    tau = af.rotor.kt_nm_s2 * float(spin @ omega**2)
    alpha = tau / af.body.inertia_kg_m2[2]
    s = plant.truth
    assert alpha > 0
    assert s.rates_rad_s[2] == pytest.approx(alpha * 0.5, rel=1e-9)
    assert s.euler_rad[2] == pytest.approx(0.5 * alpha * 0.25, rel=1e-9)
    assert np.abs(s.rates_rad_s[:2]).max() < 1e-12


def _rotation_wxyz(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_gyroscopic_coupling_conserves_angular_momentum():
    """Torque-free body with unbalanced rotors: R (I w + h_r) is constant in the world frame.

    A rotor with spin +1 turns counter-clockwise seen from above (its drag torque is a
    positive yaw moment on the body, eq. 6), so its angular momentum points up, -z in
    FRD: h_r = -Jr Omega_r z_body with Omega_r of eq. (5). That is the sign of the
    plant's default (gyro_sign = -1: p' gets +Jr q Omega_r / Ixx), the opposite of the
    sign printed in eq. (2), which does not conserve the momentum.
    """
    af = _airframe(drag_angular_nm_s_rad=(0.0, 0.0, 0.0), drag_linear_n_s_m=(0.0, 0.0, 0.0))
    af = af.model_copy(update={"rotor": af.rotor.model_copy(update={"kt_nm_s2": 1e-15})})
    spin = np.array([m.spin for m in af.motors])
    w = af.hover_speed_rad_s
    omega = np.where(spin > 0, 1.2 * w, 0.8 * w)   # roll and pitch moments still cancel
    omega_r = float(spin @ omega)
    inertia = np.diag(af.body.inertia_kg_m2)
    jr = af.rotor.inertia_kg_m2

    def momentum_drift(config):
        plant = Plant(af, config)
        plant.set_command(_cmd(af, omega))
        plant.place([0, 0, -1000], rates_rad_s=(0.3, -0.2, 0.1), omega_rad_s=omega)
        def h_world():
            s = plant.truth
            return _rotation_wxyz(s.quat_wxyz) @ (inertia @ s.rates_rad_s + np.array([0, 0, -jr * omega_r]))
        h0 = h_world()
        for _ in range(200):
            plant.advance(0.005)
        return float(np.linalg.norm(h_world() - h0) / np.linalg.norm(h0))

    assert momentum_drift(QUIET) < 1e-6   # RK4 error only
    assert momentum_drift(PlantConfig(noise=False, gyro_sign=1)) > 1e-3


def test_gyroscopic_term_against_equation_2_with_either_sign():
    """p' = c1 q r -/+ c2 q Omega_r, q' = c4 p r +/- c5 p Omega_r, Omega_r of equation (5)."""
    af = _airframe(drag_angular_nm_s_rad=(0.0, 0.0, 0.0))
    spin = np.array([m.spin for m in af.motors])
    w = af.hover_speed_rad_s
    omega = np.where(spin > 0, 1.2 * w, 0.8 * w)
    omega_r = omega[1] + omega[2] + omega[5] + omega[6] - omega[0] - omega[3] - omega[4] - omega[7]
    assert omega_r > 0
    ixx, iyy, _ = af.body.inertia_kg_m2
    jr = af.rotor.inertia_kg_m2
    for gyro_sign in (-1, 1):   # -1: the default (momentum-conserving); +1: eq. (2) as printed
        plant = Plant(af, PlantConfig(noise=False, gyro_sign=gyro_sign))
        plant.set_command(_cmd(af, omega))
        plant.place([0, 0, -10], rates_rad_s=(0.0, 0.5, 0.0), omega_rad_s=omega)
        assert plant.derivative()[10] == pytest.approx(-gyro_sign * jr / ixx * 0.5 * omega_r, rel=1e-12)
        plant.place([0, 0, -10], rates_rad_s=(0.5, 0.0, 0.0), omega_rad_s=omega)
        assert plant.derivative()[11] == pytest.approx(gyro_sign * jr / iyy * 0.5 * omega_r, rel=1e-12)


def test_rotation_through_ninety_degrees_pitch_has_no_gimbal_lock():
    af = _airframe(drag_angular_nm_s_rad=(0.0, 0.0, 0.0))
    plant = Plant(af, PlantConfig(noise=False, crash_tilt_deg=180.0))
    plant.place([0, 0, -1000], rates_rad_s=(0.0, 1.0, 0.0))
    for _ in range(400):
        plant.advance(0.005)
    q = plant.truth.quat_wxyz
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    c, s = math.cos(2.0), math.sin(2.0)
    assert ph.rotation_matrix(q) == pytest.approx(np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]), abs=1e-9)
    roll, pitch, yaw = plant.truth.euler_rad
    assert pitch == pytest.approx(math.pi - 2.0, abs=1e-9)  # beyond 90 deg: roll and yaw flip by pi
    assert abs(abs(roll) - math.pi) < 1e-9 and abs(abs(yaw) - math.pi) < 1e-9


def _faulted(af, motor, kind, effectiveness=None, seconds=0.0):
    plant = _hovering(af, PlantConfig(noise=False, crash_tilt_deg=180.0))
    before = plant.rotor_thrusts()
    plant.inject_fault(motor, kind, effectiveness, source="test")
    for _ in range(round(seconds / 0.005)):
        plant.advance(0.005)
    return plant, before


@pytest.mark.parametrize("motor", [2, 6])
def test_off_removes_exactly_that_motors_thrust(motor):
    af = load_airframe("coax_octo_paper")
    plant, before = _faulted(af, motor, "off", seconds=0.5)
    after = plant.rotor_thrusts()
    assert after[motor - 1] < 1e-9 * before[motor - 1]
    others = np.arange(8) != motor - 1
    assert after[others] == pytest.approx(before[others], rel=1e-12)
    assert plant.faults == {motor: ("off", 0.0)}


def test_off_switches_the_partner_to_single_rotor_efficiency():
    af = load_airframe("coax_octo_interference")
    plant, before = _faulted(af, 6, "off", seconds=0.5)
    after = plant.rotor_thrusts()
    assert before[4] == pytest.approx(af.coaxial.efficiency_both * af.hover_thrust_n * 1.0, rel=1e-12)
    assert after[4] == pytest.approx(before[4] * af.coaxial.efficiency_single / af.coaxial.efficiency_both, rel=1e-12)


def test_prop_loss_keeps_rpm_but_gives_no_thrust():
    af = load_airframe("coax_octo_interference")
    plant, before = _faulted(af, 3, "prop_loss", seconds=0.2)
    after = plant.rotor_thrusts()
    assert after[2] == 0.0
    assert after[3] == pytest.approx(before[3] / af.coaxial.efficiency_both, rel=1e-12)  # partner alone
    rpm = plant.sense().rpm
    assert rpm[2] == pytest.approx(af.hover_speed_rad_s * 60 / (2 * math.pi), rel=1e-12)


def test_partial_scales_thrust_and_yaw_torque():
    af = load_airframe("coax_octo_paper")
    plant, before = _faulted(af, 5, "partial", 0.6)
    assert plant.rotor_thrusts()[4] == pytest.approx(0.6 * before[4], rel=1e-12)
    d = plant.derivative()
    izz = af.body.inertia_kg_m2[2]
    spin5 = af.motors[4].spin
    assert d[12] * izz == pytest.approx(-spin5 * 0.4 * af.rotor.kt_nm_s2 * af.hover_speed_rad_s**2, rel=1e-9)


def test_stuck_freezes_the_speed_and_ok_clears():
    af = load_airframe("coax_octo_paper")
    plant, _ = _faulted(af, 3, "stuck")
    plant.set_command(np.full(8, 0.3))
    for _ in range(60):
        plant.advance(0.005)
    omega = plant.truth.omega_rad_s
    assert omega[2] == pytest.approx(af.hover_speed_rad_s, rel=1e-12)
    target = math.sqrt(0.3 * af.max_thrust_n / af.thrust_coefficient)
    assert omega[0] == pytest.approx(target, rel=1e-3)
    plant.inject_fault(3, "ok", source="test")
    for _ in range(60):
        plant.advance(0.005)
    assert plant.truth.omega_rad_s[2] == pytest.approx(target, rel=1e-3) and plant.faults == {}


def test_motor_lag_is_first_order_with_the_airframe_time_constant():
    af = load_airframe("coax_octo_paper")
    plant = Plant(af, QUIET)
    plant.place([0, 0, -10], omega_rad_s=np.zeros(8))
    plant.set_command(np.full(8, 0.4))
    plant.advance(af.rotor.time_constant_s)
    w = plant.truth.omega_rad_s[0]
    assert w == pytest.approx(af.hover_speed_rad_s * (1 - math.exp(-1)), rel=1e-8)


def test_hard_impact_is_a_crash_and_freezes_the_state():
    plant = Plant("coax_octo_paper", QUIET)
    events = []
    plant.add_listener(events.append)
    plant.place([0, 0, -10])
    for _ in range(400):
        plant.advance(0.005)
    assert plant.crashed and plant.crash_reason == "impact"
    crash = [e for e in events if e["kind"] == "crash"]
    assert len(crash) == 1 and crash[0]["speed_m_s"] == pytest.approx(math.sqrt(2 * 9.81 * 10), rel=0.05)
    frozen = plant.truth
    plant.set_command(np.ones(8))
    plant.advance(0.5)
    assert plant.truth.pos_ned_m[2] == frozen.pos_ned_m[2] == 0.0


def test_gentle_landing_is_not_a_crash():
    af = load_airframe("coax_octo_paper")
    plant = _hovering(af)
    plant.place([0, 0, -0.2], omega_rad_s=[af.hover_speed_rad_s] * 8)
    plant.set_command(np.full(8, 0.37))
    for _ in range(400):
        plant.advance(0.005)
    assert plant.on_ground and not plant.crashed and plant.truth.pos_ned_m[2] == 0.0


def test_tilt_past_sixty_degrees_is_a_crash():
    af = load_airframe("coax_octo_paper")
    plant = _hovering(af)
    plant.place([0, 0, -20], rates_rad_s=(3.0, 0.0, 0.0), omega_rad_s=[af.hover_speed_rad_s] * 8)
    for _ in range(200):
        plant.advance(0.005)
    assert plant.crashed and plant.crash_reason == "tilt"


_finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(pos=st.lists(_finite, min_size=3, max_size=3), vel=st.lists(_finite, min_size=3, max_size=3),
       euler=st.lists(st.floats(-1.2, 1.2), min_size=3, max_size=3),
       rates=st.lists(_finite, min_size=3, max_size=3),
       omega=st.lists(st.floats(0.0, 400.0), min_size=8, max_size=8),
       cmd=st.lists(st.floats(0.0, 400.0), min_size=8, max_size=8),
       gain=st.lists(st.sampled_from([0.0, 0.5, 1.0]), min_size=8, max_size=8),
       mode=st.lists(st.sampled_from([0.0, 1.0, 2.0]), min_size=8, max_size=8),
       wind=st.lists(_finite, min_size=3, max_size=3), grounded=st.booleans(),
       chute=st.sampled_from([0.0, 0.98]))
def test_numba_python_and_numpy_derivatives_agree(pos, vel, euler, rates, omega, cmd, gain, mode, wind, grounded,
                                                  chute):
    af = load_airframe("coax_octo_interference")
    plant = Plant(af, QUIET)
    x = np.concatenate([pos, vel, ph.euler_to_quat(*euler), rates, omega])
    mot = np.concatenate([cmd, gain, mode])
    prm = plant.block.prm.copy()
    prm[ph.P_CHUTE_K], prm[ph.P_CHUTE_ARM] = chute, 0.5     # an open canopy's drag and moment
    args = (x, mot, plant.block.geo, prm, np.array(wind), grounded)
    out_nb = np.zeros(ph.n_state(8))
    ph.derivative(*args, out_nb)
    out_py = [0.0] * ph.n_state(8)
    ph.derivative.py_func(*(list(map(float, a)) if isinstance(a, np.ndarray) else a for a in args), out_py)
    ref = ph.derivative_numpy(*args)
    assert out_nb == pytest.approx(ref, rel=1e-9, abs=1e-9)
    assert out_py == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_scheduled_faults_apply_at_their_exact_time():
    af = load_airframe("coax_octo_paper")
    plant = _hovering(af)
    events = []
    plant.add_listener(events.append)
    plant.schedule_fault(0.0123, 6, "off", source="scenario")
    plant.schedule_fault(0.0123, 2, "partial", 0.5, source="mavlink")
    for _ in range(4):
        plant.advance(0.005)
    assert [(e["t_s"], e["motor"], e["source"]) for e in events] == [(0.0123, 6, "scenario"), (0.0123, 2, "mavlink")]
    plant.schedule_fault(0.01, 4, "stuck", source="mavlink")  # already past: applied now
    assert events[-1]["t_s"] == 0.02 and events[-1]["requested_t_s"] == 0.01
    # splitting the interval at the fault time is the same as stepping to it
    other = _hovering(af)
    other.advance(0.0123)
    other.inject_fault(6, "off")
    other.inject_fault(2, "partial", 0.5)
    other.advance(0.02 - 0.0123)
    other.inject_fault(4, "stuck")
    assert np.abs(other.state_vector() - plant.state_vector()).max() < 1e-9  # substeps differ


def test_the_same_fault_again_changes_nothing_and_is_no_new_fault():
    af = load_airframe("coax_octo_paper")
    plant = _hovering(af)
    events = []
    plant.add_listener(events.append)
    plant.inject_fault(6, "off", source="mavlink")
    plant.advance(0.05)
    before = plant.state_vector()
    plant.inject_fault(6, "off", source="mavlink")          # a ground station's repeat
    plant.inject_fault(2, "partial", 0.5, source="mavlink")
    plant.inject_fault(2, "partial", 0.7, source="mavlink")  # another effectiveness: a change
    assert [(e["kind"], e["motor"]) for e in events] == [
        ("fault_injected", 6), ("fault_unchanged", 6), ("fault_injected", 2), ("fault_injected", 2)]
    assert plant.faults == {6: ("off", 0.0), 2: ("partial", 0.7)}
    assert np.array_equal(plant.state_vector(), before)


def test_sensor_noise_is_seeded_and_drawn_once_per_instant():
    af = load_airframe("coax_octo_paper")
    runs = []
    for seed in (7, 7, 8):
        plant = _hovering(af, PlantConfig(), seed=seed)
        frames = []
        for _ in range(20):
            plant.advance(0.005)
            a, b = plant.sense(), plant.sense()
            assert a is b
            frames.append(np.concatenate([a.gyro_rad_s, a.rpm, a.pos_ned_m]))
        runs.append(np.array(frames))
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0], runs[2])


def test_sensor_frames_use_one_draw_of_n_noise_per_frame_in_order():
    """Each frame gets the next N_NOISE numbers of the plant's noise generator, in order."""
    from sitl import sensors as sn

    af = load_airframe("coax_octo_paper")
    plant = _hovering(af, PlantConfig(), seed=5)
    twin = _hovering(af, PlantConfig(), seed=5)
    rng = np.random.default_rng(np.random.SeedSequence(5).spawn(2)[0])
    noise, out = np.zeros(sn.n_noise(8)), np.zeros(sn.n_readings(8))
    for _ in range(74):
        frame = plant.sense()
        rng.standard_normal(out=noise)
        sn.sensor_readings(twin.block.x, twin.block.mot, twin.block.geo, twin.block.prm, twin.block.air, twin.on_ground,
                           noise, twin.block.levels, np.zeros(ph.n_state(8)), out)
        got = np.concatenate([[frame.roll_rad, frame.pitch_rad, frame.yaw_rad], frame.gyro_rad_s, frame.pos_ned_m,
                              frame.vel_ned_m_s, frame.accel_body_m_s2, frame.rpm, frame.current_a,
                              [frame.pressure_alt_m]])
        assert np.array_equal(got, out[0:32])
        for p in (plant, twin):
            p.advance(0.005)


def test_motor_targets_are_clip_nan_to_zero_sqrt_and_cut_value_for_value():
    rng = np.random.default_rng(3)
    k = 1234.5
    for _ in range(200):
        c = rng.uniform(-0.5, 1.5, 8)
        c[rng.integers(0, 8, 2)] = rng.choice([np.nan, -0.0, 0.0, np.inf, -np.inf, 1.0], 2)
        cut = (rng.uniform(size=8) < 0.3).astype(float)
        held, mot = np.empty(8), np.zeros(24)
        ph.motor_targets(c, held, cut, k, mot)
        want = np.clip(c, 0.0, 1.0)
        want[np.isnan(want)] = 0.0
        w_cmd = np.sqrt(want) * k
        w_cmd[cut != 0.0] = 0.0
        assert held.tobytes() == want.tobytes() and mot[0:8].tobytes() == w_cmd.tobytes()


def test_state_row_is_truth_flattened_bit_for_bit():
    af = load_airframe("coax_octo_paper")
    plant = _hovering(af, PlantConfig(), seed=2)
    plant.place([1.0, -2.0, -10.0], euler_rad=(0.3, -0.2, 2.9), rates_rad_s=(0.1, -0.4, 0.2),
                omega_rad_s=np.linspace(0.5, 1.0, 8) * af.hover_speed_rad_s)
    plant.inject_fault(3, "off")
    plant.advance(0.0123)
    tr = plant.truth
    want = [tr.t_s, *tr.pos_ned_m, *tr.vel_ned_m_s, *tr.euler_rad, *tr.rates_rad_s, *tr.omega_rad_s, *tr.thrust_n]
    assert np.array(plant.state_row()).tobytes() == np.array(want, dtype=float).tobytes()
