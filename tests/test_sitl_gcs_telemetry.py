"""The SITL's ground-station telemetry in process: global position from the GPS origin,
the battery sagging with the motors' current, ESC_TELEMETRY agreeing with ESC_STATUS."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mav

from ftc_link.dialect import decode_esc_status, decode_esc_telemetry
from ftc_link.geo import GeoOrigin
from sitl.battery import Battery
from test_sitl_endpoint_unit import Rig

ORIGIN = GeoOrigin(-35.363261, 149.165230, 584.0)


def _frames(rig, n, controls):
    out = []
    for _ in range(n):
        out += rig.step(controls)
    return out


def test_global_position_follows_the_origin_and_the_battery_sags_under_load():
    rig = Rig(origin=ORIGIN)
    try:
        rig.hello()
        idle = _frames(rig, 220, (0.0,) * 8)
        gpos = [m for m in idle if m.get_type() == "GLOBAL_POSITION_INT"]
        assert gpos and gpos[-1].lat == round(ORIGIN.lat_deg * 1e7) and gpos[-1].lon == round(ORIGIN.lon_deg * 1e7)
        assert gpos[-1].alt == pytest.approx(584000, abs=50)
        origin = [m for m in idle if m.get_type() == "GPS_GLOBAL_ORIGIN"]
        assert origin and origin[-1].latitude == round(ORIGIN.lat_deg * 1e7)
        gps = [m for m in idle if m.get_type() == "GPS_RAW_INT"]
        assert gps and gps[-1].fix_type == mav.GPS_FIX_TYPE_3D_FIX
        rest = [m for m in idle if m.get_type() == "SYS_STATUS"][-1]
        loaded = [m for m in _frames(rig, 400, (0.6,) * 8) if m.get_type() == "SYS_STATUS"][-1]
        assert rest.current_battery < 100 < loaded.current_battery  # cA: avionics only, then the motors
        assert loaded.voltage_battery < rest.voltage_battery  # sag under load
        assert {"ATTITUDE_QUATERNION", "VFR_HUD"} <= {m.get_type() for m in idle}
    finally:
        rig.close()


@pytest.mark.parametrize("choice, status, telemetry", [("both", True, True), ("telemetry", False, True),
                                                      ("status", True, False)])
def test_esc_telemetry_carries_the_rpm_of_every_motor(choice, status, telemetry):
    rig = Rig(esc_message=choice)
    try:
        rig.hello()
        msgs = _frames(rig, 40, (0.5,) * 8)
        st = [s for s in (decode_esc_status(m) for m in msgs) if s is not None]
        te = [s for s in (decode_esc_telemetry(m) for m in msgs) if s is not None]
        assert bool(st) == status and bool(te) == telemetry
        if telemetry:
            rpm = {t.index: t.rpm for t in te[-2:]}
            assert sorted(rpm) == [0, 4] and all(r > 1000 for r in rpm[0] + rpm[4])
            assert all(c > 0.5 for c in te[-1].current_a) and te[-1].voltage_v[0] > 14.0
        if status and telemetry:
            assert abs(st[-1].rpm[0] - te[-2 if te[-1].index == 4 else -1].rpm[0]) < 50
    finally:
        rig.close()


def test_battery_model():
    b = Battery(cells=4, capacity_mah=1000.0, resistance_ohm=0.05, avionics_a=0.0)
    full = b.update(0.0, 0.0)
    assert full.voltage_v == pytest.approx(16.8) and full.remaining == 1.0
    b.update(0.0, 10.0)
    half = b.update(180.0, 10.0)  # 10 A for 3 minutes: 500 mAh
    assert half.consumed_mah == pytest.approx(500.0) and half.remaining == pytest.approx(0.5)
    assert half.voltage_v == pytest.approx(4 * 3.85 - 0.5)
    with pytest.raises(ValueError):
        Battery(cells=0)
