"""Codec round trips against pymavlink's own parser, ESC_STATUS raw decoding, tlog format."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given, strategies as st
from pymavlink.dialects.v20 import common as mavlink

from ftc_service.runtime import codec
from sitl.esc_status import pack_esc_status
from ftc_service.runtime.tlog import TlogWriter


def parse(data: bytes) -> list:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    return mav.parse_buffer(data) or []


def vehicle() -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def test_attitude_and_position_decode_with_vehicle_time():
    v = vehicle()
    att = parse(v.attitude_encode(33730, 0.1, -0.2, 3.0, 0.01, 0.02, -0.03).pack(v))[0]
    s = codec.attitude_sample(att)
    assert s.t_s == 33.73
    assert s.roll_rad == pytest.approx(0.1) and s.pitch_rad == pytest.approx(-0.2)
    assert s.yaw_rad == pytest.approx(3.0) and s.r_rad_s == pytest.approx(-0.03)
    pos = parse(v.local_position_ned_encode(1500, 1.0, 2.0, -1.0, 0.1, 0.2, -0.3).pack(v))[0]
    p = codec.position_sample(pos)
    assert p.t_s == 1.5
    np.testing.assert_allclose(p.pos_ned_m, [1, 2, -1])
    np.testing.assert_allclose(p.vel_ned_m_s, [0.1, 0.2, -0.3], rtol=1e-6)
    assert codec.message_time_s(att) == 33.73


@given(t_us=st.integers(0, 2**40), index=st.sampled_from([0, 4]),
       rpm=st.lists(st.integers(0, 20000), min_size=4, max_size=4))
def test_esc_status_round_trip_through_pymavlink_parser(t_us, index, rpm):
    v = vehicle()
    packet = pack_esc_status(v, t_us / 1e6, index, rpm)
    (msg,) = parse(packet)
    assert codec.is_esc_status(msg)
    status = codec.decode_esc_status(msg)
    assert status is not None
    assert status.index == index and list(status.rpm) == rpm
    assert status.t_s == pytest.approx(t_us / 1e6, abs=1e-6)
    assert (status.src_system, status.src_component) == (1, 1)


def test_esc_status_with_bad_crc_is_refused():
    packet = bytearray(pack_esc_status(vehicle(), 1.0, 0, [100, 200, 300, 400]))
    packet[12] ^= 0xFF
    (msg,) = parse(bytes(packet))  # pymavlink cannot check the CRC of an unknown id
    assert codec.decode_esc_status(msg) is None


def test_esc_assembler_joins_halves_of_one_instant_only():
    asm = codec.EscAssembler(8)
    half = lambda t, i, r: codec.EscStatus(t, i, (r, r, r, r), 1, 1)  # noqa: E731
    assert asm.add(half(1.0, 0, 100)) is None
    assert asm.add(half(1.01, 4, 500)) is None  # another instant: not joined
    sample = asm.add(half(1.01, 0, 110))
    assert sample is not None and sample.t_s == 1.01
    np.testing.assert_array_equal(sample.rpm, [110] * 4 + [500] * 4)
    assert asm.add(half(1.02, 8, 1)) is None  # index beyond motor 8
    assert asm.add(half(1.02, 2, 1)) is None  # not the start of a group of four


def test_esc_assembler_of_a_hexacopter_joins_two_groups_and_keeps_six_motors():
    asm = codec.EscAssembler(6)
    group = lambda t, i, r: codec.EscStatus(t, i, (r, r + 1, r + 2, r + 3), 1, 1)  # noqa: E731
    assert asm.add(group(1.0, 4, 500)) is None
    sample = asm.add(group(1.0, 0, 100))
    assert sample is not None
    np.testing.assert_array_equal(sample.rpm, [100, 101, 102, 103, 500, 501])   # slots 7, 8 unused
    assert asm.add(group(1.1, 8, 1)) is None


def test_a_command_of_fewer_motors_fills_the_message_s_eight_slots_with_zeros():
    (msg,) = parse(codec.Encoder().actuator_controls(1.0, np.full(6, 0.5)))
    assert list(msg.controls) == [0.5] * 6 + [0.0] * 2


def test_encoder_packets_parse_as_the_service():
    enc = codec.Encoder()
    packets = [enc.heartbeat(), enc.actuator_controls(1.005, np.linspace(0, 1, 8)),
               enc.statustext("FTC: motor 6 failed, mixer {6} active", "critical"),
               enc.named_value_float(2.0, "FTC_R1", 0.25), enc.command_ack(420, 0, 255, 190)]
    msgs = parse(b"".join(packets))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "SET_ACTUATOR_CONTROL_TARGET",
                                            "STATUSTEXT", "NAMED_VALUE_FLOAT", "COMMAND_ACK"]
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (1, 191) for m in msgs)
    assert [m.get_seq() for m in msgs] == [0, 1, 2, 3, 4]
    hb, act, text, nvf, ack = msgs
    assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert act.group_mlx == 0 and (act.target_system, act.target_component) == (1, 1)
    assert act.time_usec == 1_005_000
    np.testing.assert_allclose(act.controls, np.linspace(0, 1, 8), atol=1e-7)
    assert text.text == "FTC: motor 6 failed, mixer {6} active"
    assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
    assert nvf.name == "FTC_R1" and nvf.value == pytest.approx(0.25) and nvf.time_boot_ms == 2000
    assert ack.command == 420 and ack.target_system == 255


def test_tlog_is_read_back_by_mavutil(tmp_path):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    enc = codec.Encoder()
    path = tmp_path / "flight.tlog"
    with TlogWriter(path) as log:
        log.add(1_700_000_000_000_000, enc.heartbeat())
        log.add(1_700_000_000_005_000, enc.actuator_controls(0.005, np.full(8, 0.4)))
        log.flush()
        log.add(1_700_000_000_010_000, enc.statustext("FTC: hello"))
    conn = mavutil.mavlink_connection(str(path))
    seen = []
    while (m := conn.recv_match()) is not None:
        seen.append((m.get_type(), round(m._timestamp, 3)))
    assert seen == [("HEARTBEAT", 1_700_000_000.0), ("SET_ACTUATOR_CONTROL_TARGET", 1_700_000_000.005),
                    ("STATUSTEXT", 1_700_000_000.01)]
