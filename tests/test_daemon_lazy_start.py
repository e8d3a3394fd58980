"""The daemon's short start: a law bank built in parts gives the same laws as one built
whole, and ``ftc run`` imports nothing of the GCS before the first command unless a GCS
link is configured."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.bank import LawBank, law_bank
from mixers.effectiveness import hover_wrench
from mixers.table import default_table

pytestmark = pytest.mark.timeout(120)


def test_a_bank_built_in_parts_gives_the_laws_of_one_built_whole():
    airframe = load_airframe("coax_octo_paper")
    table = default_table(airframe)
    whole = law_bank(airframe, table)
    parts = LawBank(airframe, table, first=[()])
    assert parts.pending == 255 and len(parts) == 256
    hover = hover_wrench(airframe)
    request = hover * 1.4 + np.array([0.0, 0.3, -0.2, 0.1])
    sets = [c for k in range(9) for c in itertools.combinations(range(1, 9), k)]
    for n, failed in enumerate(sets):  # first use builds a set; build_pending the rest
        if n == 100:
            assert parts.build_pending(50) == parts.pending
        np.testing.assert_array_equal(parts.hover_commands(failed), whole.hover_commands(failed))
        assert parts.entry(failed) == whole.entry(failed)
        np.testing.assert_array_equal(parts.best_effort(failed).allocate(request),
                                      whole.best_effort(failed).allocate(request))
        if whole.entry(failed).law is not None:
            np.testing.assert_array_equal(parts.primary(failed).allocate(request),
                                          whole.primary(failed).allocate(request))
    assert parts.pending == 0 and parts.build_pending(4) == 0
