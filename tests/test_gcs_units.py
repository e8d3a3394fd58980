"""Ground-station control, the pure parts: mode encoding, command checks, mission protocol,
parameters and the pilot's state machine (a fake guidance, vehicle time by hand)."""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from ftc_link.geo import DEFAULT_ORIGIN, GeoOrigin, parse_origin
from ftc_service.gcs.commands import (Altitude, Arm, Denied, Disarm, GotoLocal, Reposition, RequestMessage, SetMode,
                                      Takeoff, Unsupported, Velocity, parse_command, parse_setpoint)
from ftc_service.gcs.mission import MissionStore
from ftc_service.gcs.modes import GcsMode, ModeError, base_mode, decode_px4, encode_px4, mode_from_command
from ftc_link.params import ParamTable
from ftc_service.gcs.params import GcsFlightSettings, ParamError, config_param, set_checked
from ftc_service.gcs.pilot import AUTO_DISARM_S, LandedState, Pilot, VehicleState

GCS = M.MAVLink(None, srcSystem=255, srcComponent=190)
NAN = float("nan")


def long(cmd, *p):
    p = list(p) + [0.0] * (7 - len(p))
    return M.MAVLink_command_long_message(1, 1, cmd, 0, *p)


def cint(cmd, frame, x, y, z, *p):
    p = list(p) + [0.0] * (4 - len(p))
    return M.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, *p, x, y, z)


# ----------------------------------------------------------------------------- modes
@pytest.mark.parametrize("mode, shown", [
    (GcsMode.STANDBY, "LOITER"), (GcsMode.TAKEOFF, "TAKEOFF"), (GcsMode.HOLD, "LOITER"),
    (GcsMode.GUIDED, "OFFBOARD"), (GcsMode.MISSION, "MISSION"), (GcsMode.LAND, "LAND"),
    (GcsMode.RTL, "RTL"), (GcsMode.EMERGENCY, "STABILIZED"), (GcsMode.PARACHUTE, "MANUAL")])
def test_modes_are_named_by_pymavlink_as_px4_modes(mode, shown):
    custom = encode_px4(mode)
    assert mavutil.interpret_px4_mode(base_mode(mode, True), custom) == shown
    assert base_mode(mode, True) & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert not base_mode(mode, False) & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_mavproxy_mode_codes_decode_to_the_settable_modes():
    expect = {"LOITER": GcsMode.HOLD, "MISSION": GcsMode.MISSION, "RTL": GcsMode.RTL,
              "LAND": GcsMode.LAND, "OFFBOARD": GcsMode.GUIDED, "TAKEOFF": GcsMode.TAKEOFF}
    for name, mode in expect.items():
        base, main, sub = mavutil.px4_map[name]
        assert mode_from_command(base, main, sub) is mode
    for name in ("MANUAL", "POSCTL", "ACRO", "STABILIZED"):
        with pytest.raises(ModeError):
            mode_from_command(*mavutil.px4_map[name])
    with pytest.raises(ModeError):
        mode_from_command(1, NAN, 0)
    with pytest.raises(ModeError):
        decode_px4(4, 99)


# -------------------------------------------------------------------------- commands
def test_command_arguments_are_checked_and_nan_honoured_where_mavlink_defines_it():
    assert parse_command(long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == Arm(False)
    assert parse_command(long(M.MAV_CMD_GET_HOME_POSITION)) == RequestMessage(M.MAVLINK_MSG_ID_HOME_POSITION)
    assert parse_command(long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)) == Disarm(True)
    assert parse_command(long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)) == Takeoff(None)
    assert parse_command(long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3)) == Takeoff(Altitude(3.0, True))
    assert parse_command(cint(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, 473977420, 85455940, 500.0,
                              -1)) == Reposition(pytest.approx(47.397742), pytest.approx(8.545594),
                                                 Altitude(500.0, False), None)
    rep = parse_command(long(M.MAV_CMD_DO_REPOSITION, NAN, 0, 0, NAN, NAN, NAN, 5.0))
    assert (rep.lat_deg, rep.lon_deg, rep.speed_m_s) == (None, None, None)  # NaN: unchanged / default
    bad = [long(M.MAV_CMD_COMPONENT_ARM_DISARM, NAN), long(M.MAV_CMD_COMPONENT_ARM_DISARM, 2),
           long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.inf),
           long(M.MAV_CMD_DO_SET_MODE, 1, 99, 0), long(M.MAV_CMD_DO_SET_MODE, NAN, 4, 3),
           long(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, 95.0, 8.0, 500.0),
           long(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, math.inf, 8.0, 500.0),
           cint(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_BODY_FRD, 0, 0, 1.0),
           long(M.MAV_CMD_REQUEST_MESSAGE, NAN), long(M.MAV_CMD_REQUEST_MESSAGE, 1.5)]
    for msg in bad:
        with pytest.raises(Denied):
            parse_command(msg)
    with pytest.raises(Unsupported):
        parse_command(long(M.MAV_CMD_DO_FLIGHTTERMINATION, 1))


def test_setpoints_by_type_mask():
    pos_mask = 0b0000_1111_1111_1000
    vel_mask = 0b0000_1111_1100_0111
    sp = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, pos_mask,
                                                         1, 2, -3, 0, 0, 0, 0, 0, 0, 0, 0)
    assert parse_setpoint(sp) == GotoLocal(1, 2, -3)
    sv = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, vel_mask,
                                                         0, 0, 0, 1, 0.5, 0, 0, 0, 0, NAN, 0)
    assert parse_setpoint(sv) == Velocity(1, 0.5, 0)
    bad = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, pos_mask,
                                                          NAN, 2, -3, 0, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(Denied):
        parse_setpoint(bad)


def test_geo_round_trip_and_origin_text():
    o = DEFAULT_ORIGIN
    lat, lon, alt = o.to_global(30.0, -40.0, -10.0)
    assert o.to_ned(lat, lon, alt) == pytest.approx((30.0, -40.0, -10.0), abs=1e-6)
    assert parse_origin("1.5,2.5,3") == GeoOrigin(1.5, 2.5, 3.0)
    for text in ("1,2", "a,b,c", "95,0,0"):
        with pytest.raises(ValueError):
            parse_origin(text)


# --------------------------------------------------------------------------- mission
def _item(seq, cmd=M.MAV_CMD_NAV_WAYPOINT, n=0.0, e=0.0, alt=10.0, p1=0.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    lat, lon, _ = DEFAULT_ORIGIN.to_global(n, e, 0.0)
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, p1, 0, 0, NAN,
                                              round(lat * 1e7), round(lon * 1e7), alt, 0)


def _with_src(msg):
    msg.pack(GCS)  # sets the source ids as a received message has them
    return msg


def upload(store, items, t=0.0):
    out = store.handle(_with_src(M.MAVLink_mission_count_message(1, 1, len(items), 0)), t)
    for item in items:
        assert out[-1].get_type() == "MISSION_REQUEST_INT" and out[-1].seq == item.seq
        out = store.handle(_with_src(item), t)
    return out


def test_mission_upload_download_clear_and_a_refused_item_keeps_the_old_mission():
    store = MissionStore(lambda item: (M.MAV_MISSION_DENIED, "beyond") if item.z > 40 else None)
    out = upload(store, [_item(0, M.MAV_CMD_NAV_TAKEOFF), _item(1, n=5), _item(2, M.MAV_CMD_NAV_LAND)])
    assert out[-1].get_type() == "MISSION_ACK" and out[-1].type == M.MAV_MISSION_ACCEPTED
    assert [i.command for i in store.items] == [22, 16, 21]
    out = store.handle(_with_src(M.MAVLink_mission_request_list_message(1, 1, 0)), 0)
    assert out[0].count == 3
    out = store.handle(_with_src(M.MAVLink_mission_request_message(1, 1, 1, 0)), 0)
    assert out[0].get_type() == "MISSION_ITEM" and out[0].x == pytest.approx(DEFAULT_ORIGIN.to_global(5, 0, 0)[0])
    # a refused item: ack with the reason, the old mission stays
    out = upload(store, [_item(0), _item(1, alt=45.0)])
    assert out[-1].type == M.MAV_MISSION_DENIED and "beyond" in store.notes[-1]
    assert len(store.items) == 3
    # MISSION_ITEM_INT in MAV_FRAME_GLOBAL_RELATIVE_ALT (as MAVProxy sends it) is the same frame
    upload(store, [_item(0, n=5, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT)])
    assert store.items[0].frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    upload(store, [_item(0, M.MAV_CMD_NAV_TAKEOFF), _item(1, n=5), _item(2, M.MAV_CMD_NAV_LAND)])
    out = upload(store, [_item(0, M.MAV_CMD_DO_JUMP)])
    assert out[-1].type == M.MAV_MISSION_UNSUPPORTED and len(store.items) == 3
    # fence and rally: empty
    out = store.handle(_with_src(M.MAVLink_mission_request_list_message(1, 1, M.MAV_MISSION_TYPE_FENCE)), 0)
    assert out[0].count == 0 and out[0].mission_type == M.MAV_MISSION_TYPE_FENCE
    out = store.handle(_with_src(M.MAVLink_mission_clear_all_message(1, 1, 0)), 0)
    assert out[0].type == M.MAV_MISSION_ACCEPTED and store.items == []


def test_mission_upload_retries_then_gives_up():
    store = MissionStore(retry_s=1.0, retries=2)
    store.handle(_with_src(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    assert store.tick(0.5) == []
    assert store.tick(1.0)[0].seq == 0
    assert store.tick(2.0)[0].seq == 0
    assert store.tick(3.0) == [] and "timed out" in store.notes[-1]
    assert store.handle(_with_src(_item(0)), 3.1) == []  # no upload any more


# -------------------------------------------------------------------------- params
def test_params_validate_like_the_settings_file():
    box = {"s": GcsFlightSettings()}
    p = config_param("MIS_TAKEOFF_ALT", "", lambda: box["s"], lambda m: box.__setitem__("s", m), "takeoff_altitude_m")
    table = ParamTable([p])
    set_checked(table, "MIS_TAKEOFF_ALT", 3.0)
    assert box["s"].takeoff_altitude_m == 3.0
    for bad in (0.0, 1000.0, NAN, math.inf):
        with pytest.raises(ParamError):
            set_checked(table, "MIS_TAKEOFF_ALT", bad)
    assert box["s"].takeoff_altitude_m == 3.0
    with pytest.raises(ParamError):
        set_checked(table, "NOPE", 1.0)


# --------------------------------------------------------------------------- pilot
class FakeGuidance:
    def __init__(self):
        self.calls = []
        self.target_reached = False

    def __getattr__(self, name):
        if name in ("takeoff", "goto", "velocity", "hold", "land"):
            return lambda *a: self.calls.append((name, *a[1:]))
        raise AttributeError(name)


def make_pilot():
    g = FakeGuidance()
    store = MissionStore()
    pilot = Pilot(g, GcsFlightSettings(), store)
    store._check = pilot.check_item
    pilot.origin = DEFAULT_ORIGIN
    return pilot, g, store


def test_pilot_arms_takes_off_refuses_in_flight_disarm_and_lands():
    pilot, g, _ = make_pilot()
    with pytest.raises(Denied, match="no position"):
        pilot.command(Arm())
    pilot.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
    with pytest.raises(Denied, match="not armed"):
        pilot.command(Takeoff(None))
    pilot.command(Arm())
    assert pilot.armed and pilot.mode is GcsMode.STANDBY
    pilot.command(Takeoff(None))
    assert g.calls[-1] == ("takeoff", 2.5) and pilot.mode is GcsMode.TAKEOFF
    for bad in (Takeoff(Altitude(80.0, True)),):
        pilot.state = VehicleState(1.0, (0.0, 0.0, 0.0), False, False)
        with pytest.raises(Denied):
            pilot.command(bad)
    pilot.update(VehicleState(2.0, (0.0, 0.0, -1.0), True, False))
    assert pilot.landed_state == LandedState.TAKEOFF
    with pytest.raises(Denied, match="in flight"):
        pilot.command(Disarm())
    g.target_reached = True
    pilot.update(VehicleState(5.0, (0.0, 0.0, -2.5), True, False))
    assert pilot.mode is GcsMode.HOLD and pilot.landed_state == LandedState.IN_AIR
    with pytest.raises(Denied, match="geofence"):
        pilot.command(GotoLocal(200.0, 0.0, -5.0))
    pilot.command(SetMode(GcsMode.LAND))
    assert g.calls[-1][0] == "land" and pilot.landed_state == LandedState.LANDING
    pilot.update(VehicleState(20.0, (0.0, 0.0, 0.0), False, True))
    assert not pilot.armed and pilot.mode is GcsMode.STANDBY


def test_pilot_auto_disarms_and_emergency_takes_command_away():
    pilot, g, _ = make_pilot()
    pilot.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
    pilot.command(Arm())
    pilot.update(VehicleState(1.0 + AUTO_DISARM_S + 0.1, (0.0, 0.0, 0.0), False, False))
    assert not pilot.armed
    pilot.command(Arm())
    pilot.command(Takeoff(Altitude(3.0, True)))
    pilot.update(VehicleState(20.0, (0.0, 0.0, -3.0), True, False, "emergency"))
    assert pilot.mode is GcsMode.EMERGENCY
    with pytest.raises(Denied, match="emergency"):
        pilot.command(SetMode(GcsMode.HOLD))


def test_pilot_flies_a_mission_and_reports_items_reached():
    pilot, g, store = make_pilot()
    pilot.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
    out = upload(store, [_item(0, M.MAV_CMD_NAV_TAKEOFF, alt=10), _item(1, n=20, alt=10),
                         _item(2, n=20, e=20, alt=10, p1=2.0), _item(3, M.MAV_CMD_NAV_LAND, n=20, e=20, alt=0)])
    assert out[-1].type == M.MAV_MISSION_ACCEPTED
    with pytest.raises(Denied, match="not armed"):
        pilot.command(SetMode(GcsMode.MISSION))
    pilot.command(Arm())
    pilot.command(SetMode(GcsMode.MISSION))
    assert g.calls[-1] == ("takeoff", 10.0)
    g.target_reached = True
    pilot.update(VehicleState(10.0, (0.0, 0.0, -10.0), True, False))
    assert g.calls[-1][0] == "goto" and g.calls[-1][1] == pytest.approx(20.0, abs=0.02)
    assert [m.seq for m in pilot.outbox if m.get_type() == "MISSION_ITEM_REACHED"] == [0]
    pilot.update(VehicleState(16.0, (20.0, 0.0, -10.0), True, False))
    assert g.calls[-1][2:4] == (pytest.approx(20.0, abs=0.02), 10.0)
    pilot.update(VehicleState(22.0, (20.0, 20.0, -10.0), True, False))
    assert store.current == 2  # holds 2 s there
    pilot.update(VehicleState(24.5, (20.0, 20.0, -10.0), True, False))
    assert g.calls[-1][0] == "land"
    pilot.update(VehicleState(50.0, (20.0, 20.0, 0.0), False, True))
    assert [m.seq for m in pilot.outbox if m.get_type() == "MISSION_ITEM_REACHED"] == [0, 1, 2, 3]
    assert not pilot.armed
    # a waypoint beyond the geofence radius is refused at upload, with the reason
    out = upload(store, [_item(0, n=150.0)])
    assert out[-1].type == M.MAV_MISSION_DENIED and "geofence" in store.notes[-1]


def test_pilot_rtl_climbs_flies_home_and_lands():
    pilot, g, _ = make_pilot()
    pilot.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
    pilot.command(Arm())
    pilot.command(Takeoff(Altitude(2.0, True)))
    g.target_reached = True
    pilot.update(VehicleState(5.0, (10.0, 0.0, -2.0), True, False))
    pilot.command(SetMode(GcsMode.RTL))
    assert g.calls[-1] == ("goto", 10.0, 0.0, 5.0, 3.0)
    pilot.update(VehicleState(8.0, (10.0, 0.0, -5.0), True, False))
    assert g.calls[-1] == ("goto", 0.0, 0.0, 5.0, 3.0)
    pilot.update(VehicleState(12.0, (0.0, 0.0, -5.0), True, False))
    assert g.calls[-1][0] == "land" and pilot.landed_state == LandedState.LANDING


def test_a_forced_disarm_in_flight_kills_the_motors_and_a_refused_mission_step_holds():
    pilot, g, store = make_pilot()
    pilot.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
    pilot.command(Arm())
    pilot.command(Takeoff(Altitude(3.0, True)))
    pilot.update(VehicleState(3.0, (0.0, 0.0, -3.0), True, False))
    pilot.command(Disarm(force=True))
    assert pilot.killed and not pilot.armed
    with pytest.raises(Denied, match="killed"):
        pilot.command(Arm())
    # the controller refusing a mission step: a text and a hold, no exception
    pilot2, g2, store2 = make_pilot()
    pilot2.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
    upload(store2, [_item(0, M.MAV_CMD_NAV_TAKEOFF, alt=5), _item(1, n=10, alt=5)])
    pilot2.command(Arm())
    pilot2.command(SetMode(GcsMode.MISSION))
    g2.target_reached = True

    def refuse(*args):
        raise Denied("goto refused: the vehicle is landing")
    g2.goto = refuse  # type: ignore[method-assign]
    pilot2.update(VehicleState(9.0, (0.0, 0.0, -5.0), True, False))
    assert pilot2.mode is GcsMode.HOLD and any("mission stopped" in t for t, _ in pilot2.notes)


def test_parachute_mode_takes_command_away_until_the_core_reports_the_vehicle_down():
    pilot, g, _ = make_pilot()
    pilot.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
    pilot.command(Arm())
    pilot.command(Takeoff(Altitude(3.0, True)))
    pilot.update(VehicleState(3.0, (0.0, 0.0, -3.0), True, False, "hover"))
    pilot.update(VehicleState(4.0, (0.0, 0.0, -3.0), False, False, "parachute"))  # motors cut
    assert pilot.mode is GcsMode.PARACHUTE and pilot.armed
    with pytest.raises(Denied, match="parachute"):
        pilot.command(SetMode(GcsMode.LAND))
    pilot.update(VehicleState(9.0, (0.0, 0.0, 0.0), False, True, "landed"))
    assert pilot.mode is GcsMode.STANDBY and not pilot.armed


# ---------------------------------------------------------------- issue 21, smaller items
def test_a_wrong_sequence_item_is_asked_again_a_bounded_number_of_times_then_naked():
    store = MissionStore(retries=5)
    out = store.handle(_with_src(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    assert out[-1].seq == 0
    store.handle(_with_src(_item(0)), 0.0)
    asked = []
    for k in range(50):    # a ground station answering every request for item 1 with item 0
        out = store.handle(_with_src(_item(0)), 0.01 * k)
        asked += [m.seq for m in out if m.get_type() == "MISSION_REQUEST_INT"]
        if any(m.get_type() == "MISSION_ACK" for m in out):
            break
    assert asked == [1] * 5
    assert [m.type for m in out] == [M.MAV_MISSION_INVALID_SEQUENCE] and "item 0 sent 6 times" in store.notes[-1]
    assert store.handle(_with_src(_item(1)), 1.0) == [] and store.items == []   # the upload is over
    # a stray item now and then does not end an upload: the count starts again per item
    out = store.handle(_with_src(M.MAVLink_mission_count_message(1, 1, 3, 0)), 2.0)
    for seq in range(3):
        assert store.handle(_with_src(_item(seq + 1 if seq < 2 else 0)), 2.0)[-1].seq == seq  # asked again
        out = store.handle(_with_src(_item(seq)), 2.0)
    assert out[-1].type == M.MAV_MISSION_ACCEPTED and len(store.items) == 3


def _speed_item(seq, speed):
    # as MAVSDK's upload_mission inserts it: MAV_FRAME_MISSION, param1 1 (ground speed), param2 m/s
    return M.MAVLink_mission_item_int_message(1, 1, seq, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1,
                                              1.0, speed, -1.0, 0.0, 0, 0, 0.0, 0)


def test_a_mission_with_do_change_speed_flies_the_following_legs_at_that_speed():
    pilot, g, store = make_pilot()
    pilot.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
    out = upload(store, [_item(0, M.MAV_CMD_NAV_TAKEOFF, alt=10), _speed_item(1, 2.0), _item(2, n=20, alt=10),
                         _speed_item(3, -1.0), _item(4, n=20, e=20, alt=10), _item(5, M.MAV_CMD_NAV_LAND, n=20, e=20)])
    assert out[-1].type == M.MAV_MISSION_ACCEPTED
    pilot.command(Arm())
    pilot.command(SetMode(GcsMode.MISSION))
    g.target_reached = True
    pilot.update(VehicleState(10.0, (0.0, 0.0, -10.0), True, False))
    assert g.calls[-1][0] == "goto" and g.calls[-1][-1] == 2.0          # item 2 at DO_CHANGE_SPEED's 2 m/s
    pilot.update(VehicleState(16.0, (20.0, 0.0, -10.0), True, False))
    assert g.calls[-1][0] == "goto" and g.calls[-1][-1] == 2.0          # -1: unchanged
    assert [m.seq for m in pilot.outbox if m.get_type() == "MISSION_ITEM_REACHED"] == [0, 1, 2, 3]
    # a speed above MPC_XY_VEL_MAX is refused at upload, with the reason
    out = upload(store, [_item(0, M.MAV_CMD_NAV_TAKEOFF, alt=10), _speed_item(1, 20.0)])
    assert out[-1].type == M.MAV_MISSION_INVALID_PARAM2 and "MPC_XY_VEL_MAX" in store.notes[-1]


def test_a_mode_change_is_no_statustext_of_the_pilot():
    # the HEARTBEAT shows it at once; the core's event says "FTC: mode takeoff" once
    pilot, g, _ = make_pilot()
    pilot.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
    pilot.command(Arm())
    pilot.command(Takeoff(None))
    assert pilot.mode is GcsMode.TAKEOFF
    assert not any(text.startswith("mode ") for text, _ in pilot.notes)
