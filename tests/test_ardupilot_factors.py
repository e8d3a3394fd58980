"""The Lua mixer's factor tables (mixers/ardupilot/factors.py): known answers."""

from __future__ import annotations

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.ardupilot.factors import (
    MATCH_TOL, ardupilot_mask, export_factors, exported_sets, failed_from_mask, moments,
    nominal_factors,
)
from mixers.ardupilot.frames import FRAMES
from mixers.errors import TableError
from mixers.table import TableStatus, default_table

AIRFRAMES = ["coax_octo_paper", "coax_octo_interference"]

# FRAME_CLASS 4 (octa-quad), FRAME_TYPE 1 (X) by hand: AP_MotorsMatrix adds motor k with
# angle a and yaw factor y, roll cos(a + 90) = -sin(a), pitch cos(a), and
# normalise_rpy_factors scales |sin 45| = |cos 45| and |y| = 1 to 0.5. Rows: ArduPilot motors
# 1..8 at 45, -45, -135, 135, -45, 45, 135, -135 deg, yaw +1 -1 +1 -1 +1 -1 +1 -1.
CLASS4_X = np.array([
    [-0.5, 0.5, 0.5, 1.0],
    [0.5, 0.5, -0.5, 1.0],
    [0.5, -0.5, 0.5, 1.0],
    [-0.5, -0.5, -0.5, 1.0],
    [0.5, 0.5, 0.5, 1.0],
    [-0.5, 0.5, -0.5, 1.0],
    [-0.5, -0.5, 0.5, 1.0],
    [0.5, -0.5, -0.5, 1.0],
])


@pytest.mark.parametrize("name", AIRFRAMES)
def test_nominal_is_class_4s_own_normalised_factors(name: str) -> None:
    airframe = load_airframe(name)
    assert np.array_equal(nominal_factors(airframe), CLASS4_X)
    export = export_factors(airframe)
    assert export.sets[0].mask == 0 and np.array_equal(export.sets[0].factors, CLASS4_X)


def test_class_4_in_float32_is_within_one_rounding_of_the_nominal_table() -> None:
    # ArduPilot computes cosf(radians(angle + 90)) and 0.5f * f / max in float32.
    deg_to_rad = np.float32(0.017453292519943295)
    rows = []
    for m in FRAMES[(4, 1)]:
        a = np.float32(m.angle_deg)
        rows.append([np.cos((a + np.float32(90)) * deg_to_rad), np.cos(a * deg_to_rad),
                     np.float32(m.yaw_factor)])
    raw = np.array(rows, dtype=np.float32)
    normalised = np.float32(0.5) * raw / np.abs(raw).max(axis=0)
    assert np.abs(normalised.astype(float) - CLASS4_X[:, :3]).max() <= 3e-8


@pytest.mark.parametrize("name", AIRFRAMES)
def test_every_exported_set_keeps_the_nominal_wrench_per_unit_demand(name: str) -> None:
    airframe = load_airframe(name)
    export = export_factors(airframe)
    target = moments(airframe, (), export.sets[0].factors)
    for s in export.sets:
        W = moments(airframe, s.failed, s.factors)
        if s.yaw_held:
            assert np.abs(W - target).max() <= MATCH_TOL, s.failed
        else:  # thrust, roll and pitch rows of every column; the yaw column is zero
            assert np.abs(W[:3] - target[:3]).max() <= MATCH_TOL, s.failed
            assert np.all(s.factors[:, 2] == 0.0)
        dead = [k for k in range(8) if s.mask >> k & 1]
        assert np.all(s.factors[dead] == 0.0), s.failed
        assert np.all(s.factors[:, 3] >= 0.0), s.failed


@pytest.mark.parametrize("name", AIRFRAMES)
def test_exported_sets_are_the_tables_flyable_sets(name: str) -> None:
    airframe = load_airframe(name)
    table = default_table(airframe)
    flyable = {ardupilot_mask(e.failed, airframe): e.status for e in table
               if e.status in (TableStatus.CONTROLLABLE, TableStatus.YAW_SACRIFICED)}
    assert exported_sets(airframe) == tuple(sorted(flyable))
    for s in export_factors(airframe).sets:
        assert s.status == flyable[s.mask]
        assert s.yaw_held == (s.status == TableStatus.CONTROLLABLE)


def test_throttle_column_is_the_tables_hover_thrust_ratio() -> None:
    # The throttle column reproduces the hover thrust per unit throttle, and with the paper's
    # ideal pairs it is exactly the table's minimum-energy hover, T_i / F (F = m g / 8).
    airframe = load_airframe("coax_octo_paper")
    table = default_table(airframe)
    order = [m - 1 for m in airframe.ardupilot.motor_order]  # type: ignore[union-attr]
    for s in export_factors(airframe).sets:
        ratio = table.entry(s.failed).law.u0_n / airframe.hover_thrust_n  # type: ignore[union-attr]
        assert s.factors[:, 3] == pytest.approx(ratio[order], abs=1e-9)
    single = export_factors(airframe).by_mask()[0x01]  # ArduPilot motor 1 = airframe motor 3
    assert single.failed == (3,)
    assert single.factors[:, 3] == pytest.approx([0.0, 1.0, 1.0, 1.0, 1.5, 1.5, 1.5, 0.5])


def test_mask_numbering_round_trips_and_follows_motor_order() -> None:
    airframe = load_airframe("coax_octo_paper")
    # ArduPilot motors 1-8 drive airframe motors 3, 5, 7, 1, 6, 4, 2, 8.
    assert ardupilot_mask([3], airframe) == 0x01
    assert ardupilot_mask([6], airframe) == 0x10
    assert ardupilot_mask([6, 2], airframe) == 0x50
    assert ardupilot_mask([], airframe) == 0
    for mask in range(256):
        assert ardupilot_mask(failed_from_mask(mask, airframe), airframe) == mask
    for bad in (256, -1, 2.0, True):
        with pytest.raises(ValueError, match="mixer mask"):
            failed_from_mask(bad, airframe)  # type: ignore[arg-type]


def test_airframe_without_ardupilot_section_or_with_a_wrong_order_is_refused() -> None:
    airframe = load_airframe("coax_octo_paper")
    with pytest.raises(TableError, match="no \\[ardupilot\\] section"):
        nominal_factors(airframe.model_copy(update={"ardupilot": None}))
    wrong = airframe.ardupilot.model_copy(update={"motor_order": (5, 3, 7, 1, 6, 4, 2, 8)})  # type: ignore[union-attr]
    with pytest.raises(TableError, match="does not follow from the geometry"):
        ardupilot_mask([3], airframe.model_copy(update={"ardupilot": wrong}))


def test_export_hash_is_stable_and_fits_a_float() -> None:
    airframe = load_airframe("coax_octo_paper")
    a = export_factors(airframe)
    b = export_factors(airframe, default_table(airframe))
    assert a.sha256 == b.sha256 and a.canonical_json() == b.canonical_json()
    assert 0 <= a.hash24 < 2**24 and float(np.float32(a.hash24)) == a.hash24


def test_the_companion_asks_only_for_sets_the_script_knows() -> None:
    # The ArduPilot backend requests a set when its status is in FLYABLE (else the best
    # flyable subset): exactly the sets the export holds, with the same masks.
    from ftc_service.runtime.backends.ardupilot import FLYABLE, ardupilot_mask as backend_mask

    airframe = load_airframe("coax_octo_paper")
    order = airframe.ardupilot.motor_order  # type: ignore[union-attr]
    table = default_table(airframe)
    assert exported_sets(airframe) == tuple(sorted(backend_mask(e.failed, order) for e in table
                                                   if e.status in FLYABLE))
