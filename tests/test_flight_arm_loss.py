"""A whole coaxial arm lost in hover at 20 m (``ftc bench arm-loss`` flies all 48 cases per
airframe): two of its flights here, one with rpm and one with the observer alone, and the
sweep's case list and summary."""

from __future__ import annotations

import pytest

from ftc_service.harness.bench_arm_loss import (TOUCHDOWN_LIMIT_M_S, arm_loss_cases, arm_orders, fly_arm_loss,
                                                summarize)


def test_the_sweep_flies_every_arm_in_both_orders_with_and_without_rpm() -> None:
    cases = arm_loss_cases("coax_octo_paper")
    assert len(cases) == 48
    orders = arm_orders("coax_octo_paper")
    assert orders == ((1, 2), (2, 1), (3, 4), (4, 3), (5, 6), (6, 5), (7, 8), (8, 7))   # the arms, both orders
    assert {(c["first"], c["second"]) for c in cases} == set(orders)
    assert {c["esc_hz"] for c in cases} == {0.0, 100.0} and {c["seed"] for c in cases} == {1, 2, 3}


def test_the_summary_counts_a_hard_landing_as_a_failure() -> None:
    good = {"faults": [1, 2], "seed": 1, "esc_hz": 100.0, "outcome": "landed", "touchdown_speed_m_s": 1.0,
            "drift_m": 0.2, "correct": True}
    hard = {**good, "touchdown_speed_m_s": TOUCHDOWN_LIMIT_M_S + 0.1}
    crash = {**good, "outcome": "crashed", "touchdown_speed_m_s": None, "drift_m": None, "correct": False}
    s = summarize([good, hard, crash])
    assert s["flights"] == 3 and s["landed_at_most_1.5_m_s"] == 1 and s["isolations_correct"] == 2
    assert len(s["failures"]) == 2 and s["touchdown_speed_max_m_s"] == TOUCHDOWN_LIMIT_M_S + 0.1


@pytest.mark.parametrize(("first", "second", "seed", "esc_hz"), [(1, 2, 1, 100.0), (4, 3, 2, 0.0)])
def test_a_lost_arm_lands_softly_near_where_it_failed(first: int, second: int, seed: int, esc_hz: float) -> None:
    r = fly_arm_loss("coax_octo_paper", first, second, seed, esc_hz)
    assert r["outcome"] == "landed" and r["correct"]
    assert r["touchdown_speed_m_s"] <= TOUCHDOWN_LIMIT_M_S
    assert r["drift_m"] < 1.0



@pytest.mark.parametrize(("airframe", "altitude_m", "gap_s"), [
    ("coax_octo_paper", 1.0, 0.1), ("coax_octo_paper", 8.0, 0.5),
    ("coax_octo_interference", 1.0, 0.5), ("coax_octo_interference", 8.0, 0.1)])
def test_a_whole_arm_lands_softly_observer_only(airframe: str, altitude_m: float, gap_s: float) -> None:
    # the partner 0.1 or 0.5 s after the first, no rpm: the relieved partner leaves a small
    # torque when it goes, and the loss fit's partner rule names it inside the sign table's hold-off
    import tempfile
    from pathlib import Path

    from ftc_service.harness.simulate import run_simulation
    from sitl.scenario import parse_scenario

    t0 = 10.0 + max(6.0, altitude_m)
    sc = parse_scenario({
        "name": "arm-observer", "duration_s": t0 + 1.5 * altitude_m + 15.0, "seed": 11, "airframe": airframe,
        "flight": {"takeoff_s": 2.0, "altitude_m": altitude_m, "land_s": t0 + 1.5 * altitude_m + 14.0},
        "faults": [{"t_s": t0, "motor": 5, "type": "off"}, {"t_s": t0 + gap_s, "motor": 6, "type": "off"}],
        "sitl": {"esc_telemetry_hz": 0}})
    with tempfile.TemporaryDirectory() as tmp:
        s = run_simulation(sc, Path(tmp), write_files=False)
    first, second = s["faults"]
    assert first["correct"] and second["correct"] and second["latency_s"] <= 0.15
    assert s["outcome"] == "landed" and s["touchdown_speed_m_s"] <= TOUCHDOWN_LIMIT_M_S
