"""Ambiguity classes of simultaneous double losses, against the sums of B's columns by hand."""

import itertools

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.ambiguity import coinciding_groups, hover_thrusts, pair_classes, pair_pattern
from mixers.effectiveness import moment_signs
from mixers.table import default_table

PAPER_GROUPS = [((1, 3), (2, 4)), ((1, 5), (4, 8)), ((1, 7), (2, 8)), ((2, 6), (3, 7)),
                ((3, 5), (4, 6)), ((5, 7), (6, 8))]
CANCELLING = [(1, 6), (2, 5), (3, 8), (4, 7)]


@pytest.fixture(scope="module", params=["coax_octo_paper", "coax_octo_interference"])
def frame(request):
    af = load_airframe(request.param)
    return af, default_table(af)


def test_fault_free_hover_classes(frame):
    af, table = frame
    classes = pair_classes(af, table)
    assert coinciding_groups(classes) == PAPER_GROUPS
    assert sorted(c.pair for c in classes if c.kind == "cancelling") == CANCELLING
    distinct = sorted(c.pair for c in classes if c.kind == "distinct")
    if af.name == "coax_octo_paper":
        # every controllable pair coincides or cancels: the residuals alone never decide
        assert distinct == [] and len(classes) == 16
    else:
        # with interference the adjacent-arm pairs of other spin are controllable and unique
        assert distinct == [(1, 4), (1, 8), (2, 3), (2, 7), (3, 6), (4, 5), (5, 8), (6, 7)]


def test_patterns_are_sums_of_sign_columns_in_hover():
    """Independent method: with equal thrusts and ideal pairs the pattern is the sum of the
    two motors' roll/pitch/yaw signs of (6), times L T and Kt/Kf T."""
    af = load_airframe("coax_octo_paper")
    table = default_table(af)
    t = hover_thrusts(af, table)
    assert np.allclose(t, af.weight_n / 8)
    s = moment_signs(af)
    scale = np.array([af.moment_arm_m, af.moment_arm_m, af.torque_per_thrust_m]) * t[0]
    for a, b in itertools.combinations(range(1, 9), 2):
        want = (s[:, a - 1] + s[:, b - 1]) * scale
        assert np.allclose(pair_pattern(af, (a, b), t), want)


def test_a_known_failure_separates_the_patterns():
    af = load_airframe("coax_octo_paper")
    table = default_table(af)
    classes = pair_classes(af, table, failed=(6,))
    assert sorted(c.pair for c in classes) == [(2, 4), (2, 8), (4, 8)]
    assert all(c.kind == "distinct" for c in classes)


def test_unequal_thrusts_decide_a_coinciding_pair():
    af = load_airframe("coax_octo_paper")
    table = default_table(af)
    t = np.full(8, af.weight_n / 8)
    t[0] *= 1.3     # rotor 1 pushes harder (a manoeuvre): {1,3} and {2,4} no longer look alike
    by = {c.pair: c for c in pair_classes(af, table, thrust_n=t)}
    assert by[(1, 3)].kind == "distinct"
    assert by[(2, 4)].kind == "distinct"
    assert by[(3, 7)].twins == ((2, 6),)
