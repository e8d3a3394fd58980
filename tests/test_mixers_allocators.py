"""Runtime allocators: exact where attainable, documented degradation where not, the
paper's literal law at hover, and the interface contract (normalised commands)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mixers.airframe import load_airframe
from mixers.allocators import KINDS, make_allocator
from mixers.errors import AllocationError, FaultSetError, TableError
from mixers.paper import PAPER_ENTRIES, paper_ratios
from mixers.problem import AllocationProblem
from mixers.qp import SOLVERS, QPSolver, linear_range
from mixers.table import default_table

AF = load_airframe("coax_octo_paper")
TABLE = default_table(AF)
F = AF.hover_thrust_n
T_MAX = AF.max_thrust_n
CONTROLLABLE = [e.failed for e in TABLE if e.status == "controllable"]
YAW_SACRIFICED = [e.failed for e in TABLE if e.status == "yaw_sacrificed"]
WITH_LAW = CONTROLLABLE + YAW_SACRIFICED
NO_LAW = [e.failed for e in TABLE if e.law is None]
_ALLOC: dict = {}
PROPS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def alloc(kind, failed, solver=None):
    key = (kind, failed, solver)
    if key not in _ALLOC:
        _ALLOC[key] = make_allocator(kind, AF, failed, solver=solver)
    return _ALLOC[key]


def scaled_error(p: AllocationProblem, c: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.abs(p.B @ (c * T_MAX) - v) / p.scale


def attainable_wrench(data, failed, spread: float) -> np.ndarray:
    """B T for thrusts T drawn in the bounds near the set's hover point: attainable."""
    e = TABLE.entry(failed)
    p = AllocationProblem.of(AF, failed)
    u0 = e.law.u0_n if e.law is not None else np.full(8, F)
    noise = np.array(data.draw(st.lists(st.floats(-1, 1), min_size=8, max_size=8)))
    u = np.clip(u0 + spread * F * noise, p.lo, p.hi)
    return p.B @ u


def assert_commands(c, failed):
    assert c.shape == (8,)
    assert np.all(c >= 0.0) and np.all(c <= 1.0)
    for m in failed:
        assert c[m - 1] == 0.0


# ----- exact where attainable -------------------------------------------------------
@PROPS
@given(data=st.data(), failed=st.sampled_from(CONTROLLABLE), spread=st.sampled_from([0.05, 0.3, 1.5]))
def test_table_and_qp_meet_attainable_wrenches(data, failed, spread):
    v = attainable_wrench(data, failed, spread)
    p = AllocationProblem.of(AF, failed)
    # best_effort's prioritised stages hold each result within a band that daqp may have
    # to widen 1000-fold (mixers/qp.py: 1e3 x 1e-9 x the largest bound, ~5e-6 N)
    for kind, tol in (("table", 1e-6), ("qp", 1e-6), ("best_effort", 1e-5)):
        c = alloc(kind, failed).allocate(v)
        assert_commands(c, failed)
        assert scaled_error(p, c, v).max() < tol, (kind, v)


def _hover_strictly_inside(failed) -> bool:
    e = TABLE.entry(failed)
    healthy = [m - 1 for m in range(1, 9) if m not in failed]
    u = e.hover_thrust_n[healthy]
    return bool(np.all((u > 1e-9) & (u < T_MAX - 1e-9)))


INTERIOR_HOVER = [fs for fs in CONTROLLABLE if _hover_strictly_inside(fs)]


@PROPS
@given(data=st.data(), failed=st.sampled_from(INTERIOR_HOVER))
def test_table_is_the_minimum_energy_solution_near_hover(data, failed):
    """Where no healthy motor sits at a bound at hover, the law is the QP's own solution
    near hover (with a motor at a bound it is feasible, not always minimum energy)."""
    v = attainable_wrench(data, failed, 0.02)
    c_table = alloc("table", failed).allocate(v)
    c_qp = alloc("qp", failed).allocate(v)
    assert np.sum(c_table**2) <= np.sum(c_qp**2) + 1e-9


@PROPS
@given(data=st.data(), failed=st.sampled_from(YAW_SACRIFICED))
def test_yaw_sacrificed_sets_hold_thrust_roll_pitch(data, failed):
    """Thrust, roll, pitch exactly; yaw the closest the bounds allow (LP range)."""
    p = AllocationProblem.of(AF, failed)
    v = attainable_wrench(data, failed, 0.2)
    v3 = v[:3]
    y_req = data.draw(st.floats(-0.3, 0.3))
    y_lo, y_hi = linear_range(p.B[3], p.B[:3], v3, p.lo, p.hi)
    best_yaw = min(max(y_req, y_lo), y_hi)
    for kind in ("table", "qp", "best_effort"):
        c = alloc(kind, failed).allocate(np.array([*v3, y_req]))
        assert_commands(c, failed)
        w = p.B @ (c * T_MAX)
        np.testing.assert_allclose(w[:3] / p.scale[:3], v3 / p.scale[:3], atol=1e-6)
        assert w[3] == pytest.approx(best_yaw, abs=1e-6), kind


@pytest.mark.parametrize("solver", SOLVERS)
def test_every_qp_solver_gives_the_same_allocation(solver):
    rng = np.random.default_rng(1)
    for failed in ((), (6,), (2, 6), (2, 4, 6), (2, 4, 6, 8)):
        p = AllocationProblem.of(AF, failed)
        ref = QPSolver(p.B, p.lo, p.hi, p.scale, "quadprog")
        qp = make_allocator("qp", AF, failed, solver=solver)
        for _ in range(20):
            v = p.hover + rng.normal(0, 1, 4) * p.scale * 0.3
            u_ref = ref.min_energy(v)
            c = qp.allocate(v)
            if u_ref is not None:
                np.testing.assert_allclose(c * T_MAX, u_ref, atol=1e-6)


# ----- degradation: yaw first, then roll/pitch, thrust last ----------------------------
@pytest.mark.parametrize("kind", ["table", "qp", "best_effort"])
@pytest.mark.parametrize("failed", [(), (6,), (2, 6), (2, 4, 6), (2, 4, 6, 8), (1, 3)])
def test_infeasible_requests_give_up_yaw_first(kind, failed):
    p = AllocationProblem.of(AF, failed)
    a = alloc(kind, failed)
    v = np.array([AF.weight_n, 0.02, -0.03, 5.0])  # far more yaw than any rotor set makes
    c = a.allocate(v)
    assert_commands(c, failed)
    w = p.B @ (c * T_MAX)
    np.testing.assert_allclose(w[:3], v[:3], atol=1e-6)
    _, y_hi = linear_range(p.B[3], p.B[:3], v[:3], p.lo, p.hi)
    assert w[3] == pytest.approx(y_hi, abs=1e-6)


@PROPS
@given(data=st.data(), failed=st.sampled_from(WITH_LAW), spread=st.sampled_from([0.05, 0.3, 1.0]),
       side=st.sampled_from([-1.0, 1.0]), excess=st.floats(1e-3, 2.0))
def test_unattainable_yaw_is_given_up_first(data, failed, spread, side, excess):
    """Thrust, roll, pitch attainable, yaw beyond the set's reach: the first three are met
    exactly and yaw stops at the end of its range (LP), on the side of the request."""
    p = AllocationProblem.of(AF, failed)
    v3 = attainable_wrench(data, failed, spread)[:3]
    y_lo, y_hi = linear_range(p.B[3], p.B[:3], v3, p.lo, p.hi)
    edge = y_hi if side > 0 else y_lo
    v = np.array([*v3, edge + side * excess * p.scale[3] * F])
    for kind in ("table", "qp", "best_effort"):
        c = alloc(kind, failed).allocate(v)
        assert_commands(c, failed)
        w = p.B @ (c * T_MAX)
        np.testing.assert_allclose(w[:3] / p.scale[:3], v3 / p.scale[:3], atol=1e-5, err_msg=kind)  # N; the solvers stop at ~1e-6 N on some sets, e.g. (6, 8)
        assert w[3] / p.scale[3] == pytest.approx(edge / p.scale[3], abs=1e-5), kind


def _best_thrust_and_roll_pitch(p: AllocationProblem, v: np.ndarray) -> tuple[float, float]:
    """Independent reference (closed form + clarabel QP) of the first two stages of the
    documented order, errors in newtons of rotor thrust (v / scale): the best thrust
    error, and the least 1/2 |roll/pitch error|^2 keeping that thrust."""
    import qpsolvers

    h = p.healthy
    Bs = (p.B / p.scale[:, None])[:, h]
    w = v / p.scale
    lo, hi = p.lo[h], p.hi[h]
    t = min(max(w[0], Bs[0] @ lo), Bs[0] @ hi)
    x = qpsolvers.solve_qp(Bs[1:3].T @ Bs[1:3] + 1e-10 * np.eye(h.sum()), -Bs[1:3].T @ w[1:3],
                           A=Bs[:1], b=np.array([t]), lb=lo, ub=hi, solver="clarabel")
    return abs(t - w[0]), 0.5 * float(np.sum((Bs[1:3] @ x - w[1:3]) ** 2))


@pytest.mark.filterwarnings("ignore:Converted matrix")
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(failed=st.sampled_from(WITH_LAW), dv=st.lists(st.floats(-1, 1), min_size=4, max_size=4),
       size=st.sampled_from([0.5, 2.0, 6.0]))
def test_any_request_degrades_yaw_then_roll_pitch_then_thrust(failed, dv, size):
    """For any request (feasible or not) near and far from hover, ``table``, ``qp`` and
    ``best_effort`` reach the lexicographic optimum of the documented order: the best
    thrust, then the least roll/pitch error keeping it (clarabel reference, compared on
    the squared error, to 1e-6: both solvers are that accurate there), then the yaw closest to the request among the
    allocations that keep the first three (LP range)."""
    p = AllocationProblem.of(AF, failed)
    v = p.hover + size * np.array(dv) * p.scale * F
    t_err, rp_obj = _best_thrust_and_roll_pitch(p, v)
    for kind in ("table", "qp", "best_effort"):
        c = alloc(kind, failed).allocate(v)
        assert_commands(c, failed)
        w = p.B @ (c * T_MAX)
        e = (w - v) / p.scale
        assert abs(e[0]) == pytest.approx(t_err, abs=1e-6), kind
        assert 0.5 * np.sum(e[1:3] ** 2) == pytest.approx(rp_obj, rel=1e-6, abs=1e-6), kind
        y_lo, y_hi = linear_range(p.B[3], p.B[:3], w[:3], p.lo, p.hi)
        assert w[3] / p.scale[3] == pytest.approx(min(max(v[3], y_lo), y_hi) / p.scale[3], abs=1e-5), kind


@pytest.mark.filterwarnings("ignore:Converted matrix")
@pytest.mark.parametrize("kind", ["table", "qp", "best_effort"])
@pytest.mark.parametrize("failed", [(), (6,), (2, 4, 6, 8)])
def test_infeasible_roll_keeps_thrust_and_minimises_roll_pitch_error(kind, failed):
    """Stage 2 optimum checked with an independent solver (clarabel via qpsolvers)."""
    import qpsolvers

    p = AllocationProblem.of(AF, failed)
    v = np.array([AF.weight_n, 3.0, 0.5, 0.0])  # 3 N m of roll: beyond any allocation
    c = alloc(kind, failed).allocate(v)
    w = p.B @ (c * T_MAX)
    assert w[0] == pytest.approx(v[0], abs=1e-6)
    h = p.healthy
    C = (p.B[1:3] / p.scale[1:3, None])[:, h]
    d = v[1:3] / p.scale[1:3]
    ref = qpsolvers.solve_qp(C.T @ C + 1e-12 * np.eye(h.sum()), -C.T @ d, A=p.B[:1, h],
                             b=v[:1], lb=p.lo[h], ub=p.hi[h], solver="clarabel")
    best = np.linalg.norm(C @ ref - d)
    got = np.linalg.norm((w[1:3] - v[1:3]) / p.scale[1:3])
    assert got == pytest.approx(best, rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("kind", ["table", "qp", "best_effort"])
def test_infeasible_thrust_saturates_every_healthy_motor(kind):
    failed = (2, 6)
    c = alloc(kind, failed).allocate(np.array([4 * AF.weight_n, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(c, [0 if m in failed else 1 for m in range(1, 9)], atol=1e-6)
    c = alloc(kind, failed).allocate(np.array([-5.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(c, 0.0, atol=1e-9)


@PROPS
@given(failed=st.sampled_from(NO_LAW + [()]),
       v=st.lists(st.floats(-20, 40), min_size=4, max_size=4))
def test_best_effort_works_for_any_set_and_any_request(failed, v):
    v = np.array(v) * np.array([1, 0.1, 0.1, 0.01])
    c = alloc("best_effort", failed).allocate(v)
    assert_commands(c, failed)
    p = AllocationProblem.of(AF, failed)
    thrust = p.B[0] @ (c * T_MAX)
    # the prioritised stages' band (up to ~5e-6 N, as in the exactness test above)
    assert thrust == pytest.approx(min(max(v[0], 0.0), p.B[0] @ p.hi), abs=1e-5)


# ----- the paper's law --------------------------------------------------------------
@pytest.mark.parametrize("failed", [fs for fs, r in PAPER_ENTRIES.items() if r is not None],
                         ids=lambda s: "&".join(map(str, sorted(s))) or "none")
def test_paper_allocator_reproduces_its_tables_at_hover(failed):
    c = make_allocator("paper", AF, failed).allocate(np.array([AF.weight_n, 0, 0, 0]))
    np.testing.assert_allclose(c * T_MAX / F, PAPER_ENTRIES[failed], atol=1e-12)


def test_paper_allocator_is_equation_19_when_nothing_failed():
    a = make_allocator("paper", AF, ())
    v = np.array([AF.weight_n, 0.05, -0.02, 0.01])
    L, k = AF.moment_arm_m, AF.torque_per_thrust_m
    d_r = np.array([-1, -1, -1, -1, 1, 1, 1, 1])
    d_p = np.array([-1, -1, 1, 1, 1, 1, -1, -1])
    d_y = np.array([-1, 1, 1, -1, -1, 1, 1, -1])
    omega_sq = (v[0] / AF.thrust_coefficient + d_r * v[1] / (AF.thrust_coefficient * L)
                + d_p * v[2] / (AF.thrust_coefficient * L) + d_y * v[3] / AF.rotor.kt_nm_s2) / 8
    np.testing.assert_allclose(a.allocate(v) * T_MAX, AF.thrust_coefficient * omega_sq, rtol=1e-12)


def test_paper_allocator_by_symmetry_and_its_gaps():
    ratios, how = paper_ratios(AF, {2, 4, 6})
    assert how == "Table III (1&3&5, by symmetry)"
    np.testing.assert_allclose(ratios, TABLE.entry({2, 4, 6}).hover_thrust_ratio, atol=1e-9)
    with pytest.raises(AllocationError, match="gives no solution"):
        make_allocator("paper", AF, {1, 2, 3})
    with pytest.raises(AllocationError, match="gives no solution"):
        make_allocator("paper", AF, {1, 4, 8})  # mirror image of Table III's 1&4&5


def test_paper_ratios_match_the_table_wherever_the_paper_has_a_solution():
    for e in TABLE:
        ratios, how = paper_ratios(AF, e.failed)
        if ratios is not None:
            np.testing.assert_allclose(ratios, e.hover_thrust_ratio, atol=1e-9, err_msg=how)
        elif how is not None:
            assert e.hover_thrust_ratio is None, (e.failed, how)


# ----- interface --------------------------------------------------------------------
def test_interface_attributes_and_errors():
    a = make_allocator("table", AF, [6, 2])
    assert (a.kind, a.failed, a.status) == ("table", (2, 6), "controllable")
    c = a.allocate(np.array([AF.weight_n, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(c * T_MAX / F, TABLE.entry({2, 6}).hover_thrust_ratio, atol=1e-12)
    for failed in ((1, 2), (1, 2, 3)):
        with pytest.raises(AllocationError, match="no mixer law.*best_effort"):
            make_allocator("table", AF, failed)
        assert make_allocator("qp", AF, failed).status in ("equilibrium_only", "uncontrollable")
    with pytest.raises(AllocationError, match="unknown allocator"):
        make_allocator("magic", AF, ())
    with pytest.raises(AllocationError, match="unknown QP solver"):
        make_allocator("qp", AF, (), solver="cplex")
    with pytest.raises(FaultSetError):
        make_allocator("qp", AF, (0,))
    with pytest.raises(TableError, match="rebuild"):
        make_allocator("table", load_airframe("coax_octo_interference"), (), table=TABLE)
    five = make_allocator("best_effort", AF, (1, 2, 3, 4, 5))  # beyond the table: computed
    assert five.status == "uncontrollable"
    assert set(KINDS) == {"table", "qp", "best_effort", "paper"}


def test_interference_airframe_allocations_use_its_own_B():
    af = load_airframe("coax_octo_interference")
    for failed in ((), (6,), (2, 6)):
        p = AllocationProblem.of(af, failed)
        for kind in ("table", "qp"):
            c = make_allocator(kind, af, failed).allocate(p.hover)
            np.testing.assert_allclose(p.B @ (c * af.max_thrust_n), p.hover, atol=1e-9)
