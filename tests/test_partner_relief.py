"""Partner relief (ftc_service.control.partner_relief): known answers on the shipped airframes."""

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.bank import law_bank
from mixers.effectiveness import effectiveness_matrix, hover_wrench
from mixers.table import default_table
from ftc_service.control.partner_relief import PartnerRelief, relief_directions


@pytest.mark.parametrize("name", ["coax_octo_paper", "coax_octo_interference"])
@pytest.mark.parametrize("failed", [(1,), (4,), (6,), (7,)])
def test_the_relieved_commands_give_the_same_wrench_with_the_live_partner_at_the_target(name, failed):
    af = load_airframe(name)
    laws = law_bank(af, default_table(af))
    relief = PartnerRelief(af, [failed], 0.6)
    c = np.asarray(laws.primary(failed).allocate(hover_wrench(af)), dtype=float)
    out = relief.apply(failed, c)
    b = effectiveness_matrix(af, failed) * af.max_thrust_n
    np.testing.assert_allclose(b @ out, b @ c, atol=1e-9)          # the same thrust and moments, exactly
    partners = [af.partners[m] for m in failed if af.partners[m] not in failed]
    for p in partners:
        assert c[p - 1] > relief.target + 0.05                      # the minimum-energy mixer leans on it ...
        assert out[p - 1] == pytest.approx(relief.target, abs=1e-9)  # ... the relief holds it at the target
    assert out.min() >= 0.0 and out.max() <= 1.0
    assert all(out[m - 1] == 0.0 for m in failed)


@pytest.mark.parametrize("failed", [(1, 3), (2, 7), (1, 5)])
def test_with_two_rotors_failed_the_relief_keeps_the_wrench_and_raises_no_partner(failed):
    # at hover the minimum-energy mixer of these sets has a rotor at zero already: the relief
    # moves only as far as no command leaves [0, 1] (here maybe not at all)
    af = load_airframe("coax_octo_paper")
    laws = law_bank(af, default_table(af))
    relief = PartnerRelief(af, [failed], 0.6)
    assert relief.covers(failed)
    c = np.asarray(laws.primary(failed).allocate(hover_wrench(af)), dtype=float)
    out = relief.apply(failed, c)
    b = effectiveness_matrix(af, failed) * af.max_thrust_n
    np.testing.assert_allclose(b @ out, b @ c, atol=1e-9)
    for m in failed:
        assert out[af.partners[m] - 1] <= c[af.partners[m] - 1] + 1e-12
    assert out.min() >= 0.0 and out.max() <= 1.0


def test_a_partner_already_below_the_target_and_sets_without_a_live_partner_are_left_alone():
    af = load_airframe("coax_octo_paper")
    assert relief_directions(af, ()) is None                        # nothing failed
    assert relief_directions(af, (1, 2)) is None                    # the whole arm: no live partner
    relief = PartnerRelief(af, [(1,), (1, 2)], 0.6)
    assert relief.covers((1,)) and not relief.covers((1, 2))
    low = np.full(8, 0.2)
    low[0] = 0.0
    np.testing.assert_array_equal(relief.apply((1,), low), low)      # partner 2 below the target: unchanged


def test_the_relief_stops_at_the_rotors_bounds():
    # a wrench that needs the other rotors near full thrust: the partner comes down only as far as
    # every command stays in [0, 1], and the wrench is kept
    af = load_airframe("coax_octo_paper")
    laws = law_bank(af, default_table(af))
    relief = PartnerRelief(af, [(1,)], 0.0)
    v = hover_wrench(af) * np.array([1.6, 1, 1, 1])
    c = np.asarray(laws.primary((1,)).allocate(v), dtype=float)
    out = relief.apply((1,), c)
    b = effectiveness_matrix(af, (1,)) * af.max_thrust_n
    np.testing.assert_allclose(b @ out, b @ c, atol=1e-9)
    assert out.max() <= 1.0 + 1e-12 and out.min() >= 0.0
    assert relief.target < out[1] < c[1]
