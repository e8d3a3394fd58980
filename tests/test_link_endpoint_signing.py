"""The shared link layer (ftc_link): endpoint grammar, signing keys, signer, verifier,
the serial transport over a pty, and the frame parser's counters."""

from __future__ import annotations

import asyncio
import hashlib
import os
import struct

import pytest
from pymavlink.dialects.v20 import common as mav

from ftc_link.endpoint import Mode, parse_endpoint, resolve
from ftc_link.errors import LinkConfigError
from ftc_link.framing import FrameParser, LinkStats, is_display_only
from ftc_link.signing import (EPOCH_2015_S, Signer, Verdict, Verifier, load_key_file, passphrase_key,
                              signing_timestamp, write_key_file)

pytestmark = pytest.mark.timeout(30)
KEY = passphrase_key("octoword")
NOW_S = 1_765_000_000.0  # a fixed wall clock for the tests (s since the Unix epoch)


def attitude(mav_: mav.MAVLink, t_ms: int = 1000) -> bytes:
    return mav_.attitude_encode(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav_)


# ----- endpoints ----------------------------------------------------------------------------
@pytest.mark.parametrize("text, mode, host, port", [
    ("udpin:0.0.0.0:14550", Mode.UDPIN, "0.0.0.0", 14550),
    ("udpin:127.0.0.1:0", Mode.UDPIN, "127.0.0.1", 0),
    ("udpout:localhost:14560", Mode.UDPOUT, "localhost", 14560),
    ("serial:/dev/ttyAMA0:921600", Mode.SERIAL, "/dev/ttyAMA0", 921600),
    ("serial:COM3:57600", Mode.SERIAL, "COM3", 57600),
])
def test_endpoint_grammar(text, mode, host, port):
    ep = parse_endpoint(text)
    assert (ep.mode, ep.host, ep.port) == (mode, host, port) and str(ep) == text


@pytest.mark.parametrize("text, match", [
    ("udp:1.2.3.4:5", "form"), ("udpout:127.0.0.1", "form"), ("udpin:127.0.0.1:x", "not a number"),
    ("udpout:127.0.0.1:0", "out of range"), ("udpin::14550", "host is empty"), ("tcp:a:1", "form"),
    ("udpin:127.0.0.1:70000", "out of range"), ("serial:/dev/ttyS0", "form"),
    ("serial::57600", "device is empty"), ("serial:/dev/ttyS0:0", "out of range"),
    ("udpin:a:b:1", "form"), ("udpin:127.0.0.1:²", "not a number"),
])
def test_bad_endpoints_say_what_is_wrong(text, match):
    with pytest.raises(LinkConfigError, match=match):
        parse_endpoint(text)


def test_a_host_that_does_not_resolve_is_a_config_error():
    with pytest.raises(LinkConfigError, match="does not resolve"):
        resolve(parse_endpoint("udpout:no-such-host.invalid:14560"))
    assert resolve(parse_endpoint("udpout:127.0.0.1:9")) == ("127.0.0.1", 9)


# ----- keys ---------------------------------------------------------------------------------
def test_key_is_sha256_of_the_ascii_passphrase_mavproxy_convention(tmp_path):
    # MAVProxy's signing module: passphrase_to_key = sha256(passphrase.encode('ascii'))
    assert passphrase_key("octoword") == hashlib.sha256(b"octoword").digest()
    (tmp_path / "k").write_text("  octoword  \nsecond line ignored\n")
    assert load_key_file(tmp_path / "k") == KEY
    word = write_key_file(tmp_path / "gen")
    assert load_key_file(tmp_path / "gen") == passphrase_key(word) and len(word) >= 20
    assert (tmp_path / "gen").stat().st_mode & 0o777 == 0o600


@pytest.mark.parametrize("content, match", [
    (b"", "empty"), (b"   \n", "empty"), (b"two words\n", "one word"), ("m\u00f6t\n".encode(), "ASCII")])
def test_bad_key_files_are_refused(tmp_path, content, match):
    (tmp_path / "k").write_bytes(content)
    with pytest.raises(LinkConfigError, match=match):
        load_key_file(tmp_path / "k")
    with pytest.raises(LinkConfigError, match="cannot read"):
        load_key_file(tmp_path / "missing")


# ----- signer and verifier ------------------------------------------------------------------
def pymavlink_signer(key: bytes, timestamp: int) -> mav.MAVLink:
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    m.signing.secret_key = key
    m.signing.sign_outgoing = True
    m.signing.timestamp = timestamp
    m.signing.link_id = 0
    return m


def pymavlink_receiver(key: bytes, timestamp: int) -> mav.MAVLink:
    m = mav.MAVLink(None)
    m.signing.secret_key = key
    m.signing.timestamp = timestamp
    return m


def test_our_signatures_pass_pymavlink_and_pymavlink_s_pass_ours():
    clock = lambda: NOW_S  # noqa: E731
    signer = Signer(KEY, clock=clock)
    ours = signer.sign(attitude(mav.MAVLink(None, srcSystem=1, srcComponent=1)))
    assert len(ours) == len(attitude(mav.MAVLink(None))) + 13
    got = pymavlink_receiver(KEY, signing_timestamp(NOW_S)).decode(bytearray(ours))
    assert got.get_type() == "ATTITUDE" and got._signed
    theirs = attitude(pymavlink_signer(KEY, signing_timestamp(NOW_S)))
    assert Verifier(KEY, clock=clock).check(theirs) is Verdict.OK
    assert Verifier(passphrase_key("other"), clock=clock).check(theirs) is Verdict.BAD_SIGNATURE


def test_signer_handles_several_packets_and_resigns_signed_ones():
    clock = lambda: NOW_S  # noqa: E731
    packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    two = attitude(packer, 1) + attitude(packer, 2)
    signed = Signer(KEY, clock=clock).sign(two)
    stats = LinkStats()
    msgs = FrameParser(stats, Verifier(KEY, clock=clock)).parse(signed)
    assert [m.time_boot_ms for m in msgs] == [1, 2] and stats.received == 2
    resigned = Signer(passphrase_key("gcs"), clock=clock).sign(signed)  # relayed to another link
    assert FrameParser(LinkStats(), Verifier(passphrase_key("gcs"), clock=clock)).parse(resigned)


def test_verifier_counts_unsigned_bad_and_replayed_apart_and_passes_unsigned_heartbeat_for_display():
    clock = lambda: NOW_S  # noqa: E731
    signer = Signer(KEY, clock=clock)
    packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    stats = LinkStats()
    parser = FrameParser(stats, Verifier(KEY, clock=clock))
    good = signer.sign(attitude(packer, 1))
    assert len(parser.parse(good)) == 1
    assert parser.parse(good) == [] and stats.replayed == 1  # the same packet again
    assert parser.parse(attitude(packer, 2)) == [] and stats.unsigned == 1
    bad = bytearray(signer.sign(attitude(packer, 3)))
    bad[-1] ^= 0x01
    assert parser.parse(bytes(bad)) == [] and stats.bad_signature == 1
    beat = packer.heartbeat_encode(6, 8, 0, 0, 0).pack(packer)
    shown = parser.parse(beat)
    assert len(shown) == 1 and is_display_only(shown[0]) and stats.display_only == 1
    assert not is_display_only(parser.parse(signer.sign(attitude(packer, 4)))[0])
    assert (stats.received, stats.unsigned, stats.bad_signature, stats.replayed) == (3, 1, 1, 1)


def forge_far_future(packet: bytes) -> bytes:
    """A packet signed with a wrong key and a timestamp years ahead."""
    evil = Signer(passphrase_key("attacker"), clock=lambda: NOW_S + 10 * 365 * 86400)
    return evil.sign(packet)


def test_a_forged_far_future_timestamp_does_not_lock_out_the_real_sender():
    clock = lambda: NOW_S  # noqa: E731
    packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    signer = Signer(KEY, clock=clock)
    verifier = Verifier(KEY, clock=clock)
    assert verifier.check(signer.sign(attitude(packer, 1))) is Verdict.OK
    assert verifier.check(forge_far_future(attitude(packer, 2))) is Verdict.BAD_SIGNATURE
    assert verifier.check(signer.sign(attitude(packer, 3))) is Verdict.OK  # not locked out
    # and before any real packet too (a new stream)
    fresh = Verifier(KEY, clock=clock)
    assert fresh.check(forge_far_future(attitude(packer, 2))) is Verdict.BAD_SIGNATURE
    assert fresh.check(signer.sign(attitude(packer, 4))) is Verdict.OK
    # pymavlink's own check_signature records the timestamp first: it is locked out
    rx = pymavlink_receiver(KEY, signing_timestamp(NOW_S))
    forged = bytearray(forge_far_future(attitude(packer, 5)))
    with pytest.raises(mav.MAVError):
        rx.decode(forged)
    with pytest.raises(mav.MAVError):
        rx.decode(bytearray(signer.sign(attitude(packer, 6))))


def test_a_new_stream_more_than_a_minute_old_is_a_replay():
    packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    old = Signer(KEY, clock=lambda: NOW_S - 61).sign(attitude(packer))
    assert Verifier(KEY, clock=lambda: NOW_S).check(old) is Verdict.REPLAYED
    recent = Signer(KEY, clock=lambda: NOW_S - 59).sign(attitude(packer))
    assert Verifier(KEY, clock=lambda: NOW_S).check(recent) is Verdict.OK


def test_outgoing_timestamps_are_monotonic_within_a_run_and_across_a_restart():
    wall = [NOW_S]
    first = Signer(KEY, clock=lambda: wall[0])
    stamps = [first.next_timestamp() for _ in range(1000)]  # a burst within one 10 us tick
    assert all(b > a for a, b in zip(stamps, stamps[1:])) and stamps[0] == signing_timestamp(NOW_S)
    assert first.lead_s == pytest.approx(999e-5)
    wall[0] = NOW_S - 5.0  # the wall clock stepped back: still never backwards
    assert first.next_timestamp() == stamps[-1] + 1
    wall[0] = NOW_S + 0.02  # a restart 20 ms later: a new signer starts above the old one
    restarted = Signer(KEY, clock=lambda: wall[0])
    assert restarted.next_timestamp() > stamps[-1] + 1
    assert signing_timestamp(EPOCH_2015_S + 1.0) == 100_000


def test_unknown_message_ids_are_malformed_and_esc_status_is_crc_checked():
    from ftc_link.dialect import pack_esc_status

    packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    stats = LinkStats()
    parser = FrameParser(stats)
    esc = pack_esc_status(packer, 1.0, 0, [1, 2, 3, 4])
    assert len(parser.parse(esc)) == 1
    unknown = bytearray(esc)
    unknown[7] = 0x99  # msg id 0x123 -> 0x199: unknown to the dialect
    assert parser.parse(bytes(unknown)) == [] and stats.malformed == 1
    bad = bytearray(esc)
    bad[-1] ^= 0xFF
    assert parser.parse(bytes(bad)) == [] and stats.malformed == 2 and stats.received == 1


# ----- transports ---------------------------------------------------------------------------
def test_serial_transport_over_a_pty_joins_split_frames_and_signs():
    from ftc_link.transport import SerialTransport

    master, slave = os.openpty()

    async def main():
        link = await SerialTransport.open(f"serial:{os.ttyname(slave)}:115200", signing_key=KEY)
        packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        signed = Signer(KEY).sign(attitude(packer, 7))
        os.write(master, signed[:9])  # a frame split across two reads
        await asyncio.sleep(0.05)
        os.write(master, signed[9:] + attitude(packer, 8))  # + an unsigned one: dropped
        got = await asyncio.wait_for(link.recv(), 5)
        assert got.time_boot_ms == 7
        await link.send(attitude(packer, 9))
        await asyncio.sleep(0.05)
        out = os.read(master, 4096)
        assert FrameParser(LinkStats(), Verifier(KEY)).parse(out)[0].time_boot_ms == 9
        await asyncio.sleep(0.05)
        assert link.stats.unsigned == 1 and link.stats.received == 1
        link.close()

    try:
        import termios
        attrs = termios.tcgetattr(slave)
        attrs[3] &= ~(termios.ECHO | termios.ICANON)
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        asyncio.run(main())
    finally:
        os.close(master)
        os.close(slave)


def test_udp_kernel_drops_are_counted(tmp_path):
    import socket
    import sys

    from ftc_link.transport import UdpTransport

    if not sys.platform.startswith("linux"):
        pytest.skip("SO_RXQ_OVFL is Linux only")

    async def main():
        link = await UdpTransport.open("udpin:127.0.0.1:0")
        link._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            for k in range(500):  # the loop is not running: the socket overflows
                raw.sendto(attitude(packer, k), link.local_address)
            await asyncio.sleep(0.05)
            while link.recv_nowait() is not None:
                pass
            # the kernel stamps its drop count on the next datagram it queues
            raw.sendto(attitude(packer, 999), link.local_address)
            await asyncio.wait_for(link.recv(), 5)
        got = link.stats.received - 1
        link.close()
        return got, link.stats.kernel_dropped

    received, dropped = asyncio.run(main())
    assert dropped > 0 and received + dropped == 500  # every datagram accounted for


def test_a_signed_gcs_link_relays_signed_commands_only_and_never_an_unsigned_heartbeat(tmp_path):
    from ftc_service.runtime.daemon import DaemonOptions
    from ftc_service.gcs.link import GcsLink
    from ftc_link.transport import memory_pair

    vehicle_ours, vehicle_theirs = memory_pair()
    gcs_ours, gcs_theirs = memory_pair(KEY)

    class Port:  # what GcsLink sees of the service (ftc_service.gcs.link.RelayPort)
        def monotonic(self) -> float:
            return 0.0

        def log_packet(self, packet) -> None:
            pass

        def flush_log(self) -> None:
            pass

        def to_vehicle(self, packet) -> None:
            vehicle_ours.send_nowait(packet)

        def service_ack(self, command, result, target_system, target_component) -> bytes:
            raise AssertionError("no command here is the service's")

    link = GcsLink(gcs_ours, DaemonOptions(gcs_allow_inject=True), Port())
    ground = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs_ours.feed(ground.heartbeat_encode(6, 8, 0, 0, 0).pack(ground))  # unsigned: display only
    gcs_ours.feed(ground.command_long_encode(1, 1, 420, 0, 101, 1, 3, 0, 0, 0, 0).pack(ground))  # unsigned
    gcs_ours.feed(Signer(KEY).sign(ground.command_long_encode(1, 1, 420, 0, 101, 1, 4, 0, 0, 0, 0).pack(ground)))
    while (m := gcs_ours.recv_nowait()) is not None:
        link.on_gcs_message(m)
    relayed = [vehicle_theirs.recv_nowait() for _ in range(2)]
    assert relayed[0].get_type() == "COMMAND_LONG" and relayed[0].param3 == 4 and relayed[1] is None
    assert gcs_ours.stats.unsigned == 1 and link.to_vehicle == 1


def test_daemon_signing_settings_from_flags_env_and_bad_key_files(tmp_path, monkeypatch, capsys):
    from ftc_service.cli import main
    from ftc_service.runtime.config import load_settings
    from ftc_service.runtime.daemon_cli import link_keys

    write_key_file(tmp_path / "v.key", "vehicleword")
    monkeypatch.setenv("FTC_SIGNING_KEY_FILE", str(tmp_path / "v.key"))
    settings = load_settings()
    assert link_keys(settings) == (passphrase_key("vehicleword"), None)
    settings = load_settings(gcs_signing_key_file=tmp_path / "v.key")
    assert link_keys(settings)[1] == passphrase_key("vehicleword")
    monkeypatch.delenv("FTC_SIGNING_KEY_FILE")
    (tmp_path / "bad.key").write_text("two words\n")
    for flag in ("--signing-key-file", "--gcs-signing-key-file"):
        assert main(["run", "--connect", "udpout:127.0.0.1:9", "--gcs", "udpin:127.0.0.1:0", flag,
                     str(tmp_path / "bad.key"), "--log-dir", str(tmp_path / "logs")]) == 2
        err = capsys.readouterr().err
        assert "one word" in err and "Traceback" not in err
