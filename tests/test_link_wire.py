"""The MAVLink frame layout and packing of ftc_link (wire, framing): known answers from
packets written out byte by byte, and the fuzz sets byte-identical to what they were
before the framing moved into ftc_link."""

from __future__ import annotations

import hashlib

import pytest
from pymavlink.dialects.v20 import common as mav

from ftc_link import wire
from ftc_link.dialect import EXTRA_CRC, MSG_ID_ESC_STATUS, crc_extra
from ftc_link.framing import FrameParser, LinkStats, Packer, crc_valid, fix_crc, pack_next, renumber
from ftc_link.signing import Signer, Verifier, passphrase_key
from ftc_service.harness.fuzz_data import Target, make_datagrams

# HEARTBEAT(type 2, autopilot 3, base_mode 4, custom_mode 5, system_status 6) from 1/1, seq 17
HEARTBEAT_V2 = bytes.fromhex("fd0900001101010000000500000002030406033da3")
HEARTBEAT_V1 = bytes.fromhex("fe091101010005000000020304060302e7")
# ATTITUDE(1000 ms, roll 0.1, pitch 0.2, yaw 0.3, rates 0) from 1/1, seq 17 (trailing zeros cut)
ATTITUDE_V2 = bytes.fromhex("fd1000001101011e0000e8030000cdcccc3dcdcc4c3e9a99993e2687")
KEY = passphrase_key("wireword")


def test_header_view_of_known_packets():
    h = wire.header(ATTITUDE_V2)
    assert h == wire.Header(2, 16, 0, 0, 17, 1, 1, 30)
    assert (h.header_len, h.signed, h.frame_len) == (10, False, len(ATTITUDE_V2))
    h1 = wire.header(HEARTBEAT_V1)
    assert h1 == wire.Header(1, 9, 0, 0, 17, 1, 1, 0) and h1.frame_len == len(HEARTBEAT_V1)
    assert wire.header(b"\xfd\x09\x00") is None and wire.header(b"\x00" * 20) is None
    assert wire.header(b"") is None
    assert wire.msg_id(ATTITUDE_V2) == 30 and wire.msg_id(HEARTBEAT_V1) == 0
    assert wire.msg_id(ATTITUDE_V2[:9]) is None and wire.msg_id(b"\xfe\x00\x00\x00\x00") is None
    assert wire.header_ids(ATTITUDE_V2) == (30, 1, 1) and wire.header_ids(HEARTBEAT_V1) == (0, 1, 1)
    assert wire.system_at(ATTITUDE_V2) == 5 and wire.system_at(HEARTBEAT_V1) == 3


def test_crc_known_answers():
    assert wire.crc_end(HEARTBEAT_V2) == 19 and wire.crc_end(HEARTBEAT_V1) == 15
    assert wire.crc_end(HEARTBEAT_V2[:-1]) is None and wire.crc_end(b"\xfd") is None
    assert wire.crc_end(b"\x55" * 30) is None
    assert wire.stored_crc(HEARTBEAT_V2, 19) == 0xA33D == wire.frame_crc(HEARTBEAT_V2, 19, 50)
    assert wire.frame_crc(HEARTBEAT_V1, 15, 50) == 0xE702
    assert wire.crc_ok(ATTITUDE_V2, 39) and not wire.crc_ok(ATTITUDE_V2, 40)
    assert not wire.crc_ok(ATTITUDE_V2 + b"\0", 39) and not wire.crc_ok(HEARTBEAT_V1, 50)
    signed = Signer(KEY, clock=lambda: 1.7e9).sign_packet(ATTITUDE_V2)
    assert wire.header(signed).signed and wire.crc_ok(signed, 39)


def test_crc_extra_knows_pymavlink_and_the_added_ids_which_do_not_overlap():
    assert not set(EXTRA_CRC) & set(mav.mavlink_map)  # lookup order does not matter
    assert crc_extra(0) == 50 and crc_extra(30) == 39 and crc_extra(MSG_ID_ESC_STATUS) == 10
    assert crc_extra(11030) == 144 and crc_extra(11031) == 133 and crc_extra(60000) is None


def test_fix_crc_and_crc_valid():
    for packet in (HEARTBEAT_V2, HEARTBEAT_V1, ATTITUDE_V2):
        assert crc_valid(packet) and crc_valid(packet + b"tail")  # a frame at the start
        broken = bytearray(packet)
        broken[-3] ^= 0x5A  # a payload byte
        assert not crc_valid(broken)
        assert fix_crc(broken) and crc_valid(broken) and broken[-2:] != packet[-2:]
    unknown = bytearray(HEARTBEAT_V2)
    unknown[7] = 0x77  # message id 0x77 (119): pymavlink knows it, so the CRC is fixable
    assert fix_crc(unknown) and crc_valid(unknown)
    unknown[7], unknown[9] = 0x34, 0x12  # 0x120034: nobody's
    before = bytes(unknown)
    assert not fix_crc(unknown) and not crc_valid(unknown) and bytes(unknown) == before
    assert not fix_crc(bytearray(HEARTBEAT_V2[:-1])) and not crc_valid(b"")


def test_renumber_is_the_packet_packed_with_the_next_sequence_unsigned():
    vehicle = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    vehicle.seq = 200
    expected = vehicle.attitude_encode(1000, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(vehicle)
    relay = mav.MAVLink(None, srcSystem=9, srcComponent=9)  # its ids are not used, its sequence is
    relay.seq = 200
    signed = Signer(KEY, clock=lambda: 1.7e9).sign_packet(ATTITUDE_V2)
    assert renumber(signed, relay) == expected and relay.seq == 201
    relay.seq = 255
    out = renumber(ATTITUDE_V2, relay)
    assert out[4] == 255 and relay.seq == 0 and crc_valid(out)
    odd = bytearray(ATTITUDE_V2)
    odd[7], odd[9] = 0x34, 0x12
    assert renumber(odd, relay) is odd and relay.seq == 0  # CRC_EXTRA unknown: unchanged


def test_pack_next_and_packer_number_and_sign():
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    link.seq = 17
    assert pack_next(link, link.heartbeat_encode(2, 3, 4, 5, 6)) == HEARTBEAT_V2 and link.seq == 18
    link.seq = 17
    assert pack_next(link, link.heartbeat_encode(2, 3, 4, 5, 6), True) == HEARTBEAT_V1
    link.seq = 255
    pack_next(link, link.heartbeat_encode(2, 3, 4, 5, 6))
    assert link.seq == 0
    packer = Packer(1, 1, seq=17)
    msg = packer.mav.heartbeat_encode(2, 3, 4, 5, 6)
    assert packer.pack(msg) == HEARTBEAT_V2 and packer.pack(msg)[4] == 18 and packer.mav.seq == 19
    fixed = Packer(1, 1, numbered=False, seq=17)
    assert [fixed.pack(msg) for _ in range(3)] == [HEARTBEAT_V2] * 3 and fixed.mav.seq == 17
    signed = Packer(1, 1, Signer(KEY, clock=lambda: 1.7e9), seq=17)
    out = signed.pack(msg)
    assert out == Signer(KEY, clock=lambda: 1.7e9).sign_packet(HEARTBEAT_V2)
    parser = FrameParser(LinkStats(), Verifier(KEY, clock=lambda: 1.7e9))
    assert [m.get_type() for m in parser.parse(out)] == ["HEARTBEAT"]
    assert signed.pack(msg, force_mavlink1=True)[0] == wire.MAGIC_V1  # MAVLink 1: never signed


# sha256 of each fuzz set (seed 7, 150 random, 300 mutated, signed ones at 1.7e9 s),
# taken before the framing moved into ftc_link: the datagrams must not change
FUZZ_SHA256 = {
    ("gcs", False): "c5392f129e1e0809c623ea739444f843ddc593028d7c97023fb7a9ba9529c09d",
    ("gcs", True): "77c506776a5c82d5aef312023d5a49c6b18fb50c662ec831ae0f8c1acfdc1996",
    ("sitl", False): "c953a14fdc9dbc58be3b867e3d3f48b502a760514a93cf6b01cd8a80ae5b1fe6",
    ("sitl", True): "8202a92edc79b62a04bb1298eaa75fa90e2d93618eec27cf8aa688295b3c6a4e",
    ("vehicle", False): "f99a438c678354aafe5ac82396a268ec1dac2ef575f94e57067f2b8956204c80",
    ("vehicle", True): "ee857299dc9ebe5c60a4b98f3d543e03c576b9436cafef94a6e91e6a7ca347d3",
}


@pytest.mark.parametrize("target,signed", sorted(FUZZ_SHA256))
def test_fuzz_datagrams_are_byte_identical(target: str, signed: bool):
    fs = make_datagrams(Target(target), 7, 150, 300, passphrase_key("sitlword") if signed else None,
                        now_s=1.7e9)
    digest = hashlib.sha256(b"".join(len(d).to_bytes(2, "little") + d for d in fs.datagrams)).hexdigest()
    assert digest == FUZZ_SHA256[(target, signed)]
