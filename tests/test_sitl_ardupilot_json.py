"""ftc sitl --ardupilot-json: the plant as ArduPilot's JSON physics backend, against a scripted
peer speaking ArduPilot's servo packets (libraries/SITL/SIM_JSON.cpp); CI has no ArduPilot.

The unit tests drive :class:`sitl.ardupilot_json.physics.JsonPhysics` through its memory seam
(bytes in, bytes out) and the side port through a memory socket with a manual clock; the
last tests run the command over real UDP on loopback.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from mixers.airframe import load_airframe
from mixers.ardupilot.curve import ThrustCurve
from sitl.ardupilot_json.packet import (BAD_MAGIC, BAD_SIZE, MAGIC_16, MAGIC_32, ServoPacket, decode_servo,
                                        encode_servo)
from sitl.ardupilot_json.physics import JsonPhysics, motor_commands, specific_force_body
from sitl.ardupilot_json.side_port import SidePort
from sitl.errors import SitlError
from sitl.plant import Plant, PlantConfig
from sitl.truth import RunLogs, read_truth

REPO = Path(__file__).resolve().parents[1]
CURVE = ThrustCurve()
ORDER = load_airframe("coax_octo_paper").ardupilot.motor_order  # type: ignore[union-attr]
G = 9.81


def pwm_for(thrust_fraction: float) -> int:
    return int(round(float(CURVE.pwm_from_thrust(thrust_fraction))))


def physics(config: PlantConfig | None = None, faults=(), logs=None) -> JsonPhysics:
    def make() -> Plant:
        plant = Plant("coax_octo_paper", config or PlantConfig(noise=False))
        for t_s, motor in faults:
            plant.schedule_fault(t_s, motor, "off")
        return plant
    return JsonPhysics(make, logs=logs)


class Peer:
    """ArduPilot's side of the protocol: frame counts that grow by one per reply."""

    def __init__(self, phys: JsonPhysics, rate_hz: int = 1200, channels: int = 16) -> None:
        self.phys, self.rate_hz, self.channels, self.frame = phys, rate_hz, channels, 0

    def send(self, pwm) -> dict | None:
        reply = self.phys.handle(encode_servo(self.rate_hz, self.frame, pwm, self.channels))
        self.frame += 1
        return None if reply is None else json.loads(reply)

    def run(self, seconds: float, pwm) -> dict:
        for _ in range(round(seconds * self.rate_hz)):
            last = self.send(pwm)
        return last


# ----- the packet and the reply ------------------------------------------------------------
def test_servo_packets_of_16_and_32_channels_decode_and_bad_ones_say_why():
    pkt = decode_servo(encode_servo(1200, 7, [1100 + k for k in range(16)]))
    assert pkt == ServoPacket(1200, 7, tuple(1100 + k for k in range(16)))
    raw32 = encode_servo(400, 2**32 - 1, [1500] * 32, channels=32)
    assert len(raw32) == 2 + 2 + 4 + 64 and int.from_bytes(raw32[:2], "little") == MAGIC_32
    assert decode_servo(raw32) == ServoPacket(400, 2**32 - 1, (1500,) * 32)
    raw16 = encode_servo(1200, 0, [1000] * 16)
    assert len(raw16) == 40 and int.from_bytes(raw16[:2], "little") == MAGIC_16
    assert decode_servo(raw16[:-1]) == BAD_SIZE and decode_servo(raw16 + b"\0") == BAD_SIZE
    assert decode_servo(b"\x1a") == BAD_SIZE and decode_servo(b"") == BAD_SIZE
    assert decode_servo(b"\x00\x00" + raw16[2:]) == BAD_MAGIC
    assert decode_servo(raw32[:40]) == BAD_SIZE  # a 32-channel magic on a 16-channel body


def test_the_reply_is_newline_framed_compact_json_with_the_fields_arducopter_requires():
    raw = physics().handle(encode_servo(1200, 0, [0] * 16))
    assert raw is not None and raw.startswith(b"\n") and raw.endswith(b"\n") and raw.count(b"\n") == 2
    text = raw.decode()
    # ArduPilot's parser skips exactly `":` after a key and reads vectors with "[%f, %f, %f]"
    for key in ('"timestamp":', '"imu":{', '"gyro":[', '"accel_body":[', '"position":[', '"velocity":[',
                '"quaternion":['):
        assert key in text, key
    body = json.loads(text)
    assert set(body) == {"timestamp", "imu", "position", "velocity", "quaternion"}
    assert [len(body["imu"]["gyro"]), len(body["imu"]["accel_body"]), len(body["position"]),
            len(body["velocity"]), len(body["quaternion"])] == [3, 3, 3, 3, 4]


# ----- the physics: frames, units, truth -------------------------------------------------------
def test_on_the_ground_at_rest_the_imu_reads_minus_g_and_timestamps_step_by_the_frame_time():
    phys = physics()
    peer = Peer(phys, rate_hz=1000)
    stamps = [peer.send([1000] * 8)["timestamp"] for _ in range(50)]  # armed, motors at PWM_MIN: no thrust
    assert np.diff(stamps) == pytest.approx([0.001] * 49, abs=1e-12)
    assert stamps[0] == pytest.approx(0.001, abs=1e-12)
    last = peer.send([1000] * 8)
    assert last["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -G], abs=1e-9)
    assert last["position"] == [0.0, 0.0, 0.0] and last["velocity"] == [0.0, 0.0, 0.0]
    assert last["quaternion"] == [1.0, 0.0, 0.0, 0.0] and last["imu"]["gyro"] == [0.0, 0.0, 0.0]
    peer1200 = Peer(physics(), rate_hz=1200)
    t = [peer1200.send([1000] * 8)["timestamp"] for _ in range(1200)]
    assert np.diff(t) == pytest.approx(1 / 1200, abs=1e-9)  # the plant's clock rounds to the ns
    assert t[-1] == pytest.approx(1.0, abs=1e-6)


def test_take_off_thrust_climbs_and_the_reply_matches_the_plants_truth_in_ned_and_frd():
    phys = physics()
    peer = Peer(phys)
    peer.run(0.5, [pwm_for(0.6)] * 8)  # 0.6 of max thrust each: 1.5 x the weight
    before = peer.send([pwm_for(0.6)] * 8)
    after = peer.send([pwm_for(0.6)] * 8)
    truth = phys.plant.truth
    assert not truth.on_ground and truth.pos_ned_m[2] < -0.1  # up is -z (NED)
    assert after["position"] == pytest.approx(truth.pos_ned_m.tolist(), abs=1e-12)
    assert after["velocity"] == pytest.approx(truth.vel_ned_m_s.tolist(), abs=1e-12)
    assert after["quaternion"] == pytest.approx(truth.quat_wxyz.tolist(), abs=1e-12)
    assert after["imu"]["gyro"] == pytest.approx(truth.rates_rad_s.tolist(), abs=1e-12)
    assert after["velocity"][2] < 0.0 and after["timestamp"] == pytest.approx(truth.t_s, abs=1e-12)
    # specific force in free climb: what the velocity does, minus gravity, in the (level) body frame
    dt = after["timestamp"] - before["timestamp"]
    accel_z = (after["velocity"][2] - before["velocity"][2]) / dt
    f = after["imu"]["accel_body"]
    assert f[2] == pytest.approx(accel_z - G, rel=2e-3) and f[2] < -G - 3.0
    assert abs(f[0]) < 1e-6 and abs(f[1]) < 1e-6
    weight_n = phys.plant.airframe.body.mass_kg * G
    assert -f[2] == pytest.approx(phys.plant.rotor_thrusts().sum() / phys.plant.airframe.body.mass_kg, rel=0.05)
    assert phys.plant.rotor_thrusts().sum() > 1.3 * weight_n


def test_the_specific_force_is_gravitys_reaction_in_the_body_frame_at_any_attitude():
    half = np.sqrt(0.5)
    assert specific_force_body(np.array([1.0, 0, 0, 0]), np.zeros(3), G) == pytest.approx([0, 0, -G])
    # rolled 90 deg right (right side down): body y points down, the reaction reads along -y
    assert specific_force_body(np.array([half, half, 0, 0]), np.zeros(3), G) == pytest.approx([0, -G, 0], abs=1e-12)
    # pitched 90 deg nose up: body x points up, so the support force reads +g along x
    assert specific_force_body(np.array([half, 0, half, 0]), np.zeros(3), G) == pytest.approx([G, 0, 0], abs=1e-12)
    # free fall reads nothing; yaw changes nothing for a vertical force
    assert specific_force_body(np.array([half, 0, 0, half]), np.array([0, 0, G]), G) == pytest.approx([0, 0, 0])


def test_channel_k_drives_airframe_motor_motor_order_k_through_the_pinned_curve():
    assert ORDER == (3, 5, 7, 1, 6, 4, 2, 8)
    for k in range(1, 9):
        pwm = [1000] * 8
        pwm[k - 1] = pwm_for(0.5)
        command, bad = motor_commands(np.array(pwm), ORDER, CURVE)
        expected = np.zeros(8)
        expected[ORDER[k - 1] - 1] = 0.5
        assert command == pytest.approx(expected, abs=1e-3) and bad == 0
    phys = physics()
    phys.handle(encode_servo(1200, 0, [pwm_for(0.25)] * 4 + [1000] * 4))
    held = phys.plant.command
    assert held[[m - 1 for m in ORDER[:4]]] == pytest.approx([0.25] * 4, abs=2e-3)
    assert held[[m - 1 for m in ORDER[4:]]] == pytest.approx([0.0] * 4)


# ----- bad input ---------------------------------------------------------------------------------
def test_wrong_size_or_magic_is_counted_and_dropped_without_a_step():
    phys = physics()
    peer = Peer(phys)
    peer.send([1000] * 8)
    t0 = phys.plant.t_s
    good = encode_servo(1200, 1, [1000] * 16)
    assert phys.handle(good[:-2]) is None and phys.handle(good + b"xx") is None
    assert phys.handle(b"\x00\x00" + good[2:]) is None and phys.handle(b"garbage") is None
    assert phys.handle(encode_servo(0, 1, [1000] * 16)) is None  # frame rate 0: no frame time
    assert phys.plant.t_s == t0
    assert (phys.counters["bad_size"], phys.counters["bad_magic"], phys.counters["bad_frame_rate"]) == (2, 2, 1)
    assert phys.counters["frames"] == 1 and phys.handle(good) is not None and phys.plant.t_s > t0


def test_a_repeated_frame_does_not_step_and_gets_the_same_reply():
    phys = physics()
    first = phys.handle(encode_servo(1200, 0, [pwm_for(0.6)] * 8))
    again = phys.handle(encode_servo(1200, 0, [2000] * 8))  # ArduPilot's resend after 1 s
    assert again == first and phys.plant.t_s == pytest.approx(1 / 1200, abs=1e-9)
    assert phys.counters["repeated_frames"] == 1 and phys.counters["frames"] == 1
    assert phys.plant.command == pytest.approx([0.6] * 8, abs=2e-3)  # the resend's PWM is not applied


def test_a_frame_count_going_back_reinitialises_the_plant_and_its_scenario(tmp_path):
    logs = RunLogs(tmp_path)
    phys = physics(faults=[(0.2, 6)], logs=logs)
    restarted = []
    phys.on_restart = restarted.append
    peer = Peer(phys)
    peer.run(0.5, [pwm_for(0.6)] * 8)
    old = phys.plant
    assert old.faults and not old.on_ground
    peer.frame = 0  # ArduPilot restarted
    reply = peer.send([1000] * 8)
    assert phys.counters["restarts"] == 1 and restarted == [phys.plant] and phys.plant is not old
    assert reply["timestamp"] == pytest.approx(1 / 1200, abs=1e-9) and reply["position"] == [0.0, 0.0, 0.0]
    assert phys.plant.faults == {}  # the scenario's fault is scheduled again ...
    peer.run(0.3, [1000] * 8)
    assert 6 in phys.plant.faults  # ... and applies at its time
    logs.close()
    kinds = [r["kind"] for r in read_truth(tmp_path / "truth.jsonl")]
    assert kinds.count("fault_injected") == 2 and "physics_reset" in kinds
    times = [float(line.split(",")[0]) for line in (tmp_path / "state.csv").read_text().splitlines()[1:]]
    assert times[0] == 0.0 and times.count(0.0) == 2  # the state rows start again at t = 0


def test_pwm_out_of_range_stops_that_motor_and_is_counted_and_zero_is_an_unpowered_output():
    command, bad = motor_commands(np.array([2500, 850, 0, 950, 2050, 65535, 1500, 2100]), ORDER, CURVE)
    by_channel = command[[m - 1 for m in ORDER]]
    assert bad == 3  # 2500, 850, 65535; 0 is an unpowered output, not an error
    assert by_channel[[0, 1, 2, 5]] == pytest.approx([0.0] * 4)
    assert by_channel[3] == 0.0 and by_channel[4] == 1.0 and by_channel[7] == 1.0  # 950 / 2050 / 2100: the curve clips
    assert by_channel[6] == pytest.approx(float(CURVE.thrust_from_pwm(1500)))
    phys = physics()
    phys.handle(encode_servo(1200, 0, [2500] + [pwm_for(0.5)] * 7))
    assert phys.counters["pwm_out_of_range"] == 1 and phys.plant.command[ORDER[0] - 1] == 0.0


def test_32_channel_packets_step_as_16_channel_ones():
    a, b = physics(), physics()
    ra = Peer(a, channels=16).run(0.3, [pwm_for(0.6)] * 8)
    rb = Peer(b, channels=32).run(0.3, [pwm_for(0.6)] * 8 + [1500] * 24)
    assert ra == rb


def test_silence_holds_the_plant_while_the_side_port_keeps_its_heartbeat():
    phys = physics()
    Peer(phys).run(0.1, [pwm_for(0.6)] * 8)
    sock, wall = MemorySock(), [100.0]
    side = SidePort(phys.plant, sock, esc_hz=50.0, clock=lambda: wall[0])
    side.handle_datagram(gcs_heartbeat(), ("127.0.0.1", 5000))
    t0, x0 = phys.plant.t_s, phys.plant.state_vector()
    before = len(messages(sock.sent, "HEARTBEAT"))
    for _ in range(60):  # 3 wall seconds of silence from ArduPilot
        wall[0] += 0.05
        side.housekeeping()
    assert phys.plant.t_s == t0 and np.array_equal(phys.plant.state_vector(), x0)
    assert len(messages(sock.sent, "HEARTBEAT")) - before >= 2


def test_a_parachute_channel_releases_only_on_a_rise_from_its_off_value():
    phys = physics(PlantConfig(noise=False, parachute=True))
    peer = Peer(phys)
    climb = [pwm_for(0.6)] * 8
    peer.run(2.5, climb + [0] * 8)  # channel 9 unassigned (0): nothing
    assert -phys.plant.truth.pos_ned_m[2] > 10.0 and not phys.plant.parachute_released
    peer.run(0.1, climb + [1500] * 8)  # a constant high without an off value first: nothing
    assert not phys.plant.parachute_released
    peer.run(0.1, climb + [1100] * 8)  # CHUTE_SERVO_OFF
    peer.send(climb + [1300] * 8)  # CHUTE_SERVO_ON
    assert phys.plant.parachute_released


def test_an_airframe_without_an_ardupilot_section_is_refused_by_name():
    bare = load_airframe("coax_octo_paper").model_copy(update={"ardupilot": None, "name": "bare_octo"})
    with pytest.raises(SitlError, match="bare_octo.*no \\[ardupilot\\] section"):
        JsonPhysics(lambda: Plant(bare, PlantConfig(noise=False)))


# ----- the side port: inject and ESC telemetry in ArduPilot's numbering ---------------------------
class MemorySock:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def sendto(self, data: bytes, address) -> int:
        self.sent.append(bytes(data))
        return len(data)

    def send(self, data: bytes) -> int:
        self.sent.append(bytes(data))
        return len(data)


_GCS = apm.MAVLink(None, srcSystem=255, srcComponent=190)


def gcs_heartbeat() -> bytes:
    return _GCS.heartbeat_encode(apm.MAV_TYPE_GCS, apm.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(_GCS)


def messages(raw: list[bytes], kind: str) -> list:
    parser = apm.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for data in raw:
        out += [m for m in parser.parse_buffer(data) or [] if m.get_type() == kind]
    return out


def test_inject_on_the_side_port_stops_a_motor_and_its_esc_reports_it_in_ardupilot_numbering():
    phys = physics()
    sock = MemorySock()
    side = SidePort(phys.plant, sock, esc_hz=50.0, clock=lambda: 0.0)
    addr = ("127.0.0.1", 5000)
    side.handle_datagram(gcs_heartbeat(), addr)
    idle = [pwm_for(0.35)] * 8  # below the weight (hover is 0.4): on the ground, rotors spinning
    peer = Peer(phys)
    for _ in range(240):
        peer.send(idle)
        side.after_step()
    inject = _GCS.command_long_encode(1, 1, apm.MAV_CMD_INJECT_FAILURE, 0, 101, 1, 6, 0, 0, 0, 0).pack(_GCS)
    side.handle_datagram(inject, addr)
    acks = messages(sock.sent, "COMMAND_ACK")
    assert acks and acks[-1].result == apm.MAV_RESULT_ACCEPTED and phys.plant.faults == {6: ("off", 0.0)}
    sock.sent.clear()
    for _ in range(600):  # 0.5 s: the stopped rotor spins down with the motor lag
        peer.send(idle)
        side.after_step()
    first = messages(sock.sent, "ESC_TELEMETRY_1_TO_4")
    second = messages(sock.sent, "ESC_TELEMETRY_5_TO_8")
    assert len(first) == len(second) == 25  # 50 Hz of plant time
    rpm = list(first[-1].rpm) + list(second[-1].rpm)
    esc = ORDER.index(6)  # ArduPilot's ESC 5 drives airframe motor 6
    assert rpm[esc] < 0.05 * max(rpm)
    assert all(r > 0.5 * max(rpm) for k, r in enumerate(rpm) if k != esc)
    true_rpm = phys.plant.truth.omega_rad_s * 60 / (2 * np.pi)
    assert rpm == pytest.approx([true_rpm[m - 1] for m in ORDER], abs=1.0)
    kinds = {m.get_type() for m in apm_all(sock.sent)}
    assert kinds <= {"ESC_TELEMETRY_1_TO_4", "ESC_TELEMETRY_5_TO_8", "HEARTBEAT"}


def apm_all(raw: list[bytes]) -> list:
    parser = apm.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for data in raw:
        out += [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    return out


def test_motor_commands_on_the_side_port_are_refused():
    phys = physics()
    side = SidePort(phys.plant, MemorySock(), esc_hz=0.0, clock=lambda: 0.0)
    cmd = _GCS.set_actuator_control_target_encode(0, 0, 1, 1, [0.9] * 8).pack(_GCS)
    side.handle_datagram(gcs_heartbeat(), ("127.0.0.1", 5000))
    side.handle_datagram(cmd, ("127.0.0.1", 5000))
    side.handle_datagram(cmd, ("127.0.0.1", 5000))
    assert side.counters["motor_commands_refused"] == 2 and phys.plant.t_s == 0.0
    assert phys.plant.command == pytest.approx([0.0] * 8)


# ----- the command over real UDP ------------------------------------------------------------------
def start(*extra: str) -> tuple[subprocess.Popen, int, int]:
    cmd = [sys.executable, "-m", "sitl.cli", "--ardupilot-json", "--json-listen", "udpin:127.0.0.1:0",
           "--listen", "udpin:127.0.0.1:0", *extra]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=REPO)
    line = ""
    while "JSON physics on" not in line:
        line = proc.stderr.readline()
        assert line, "ftc sitl exited before listening"
    json_port = int(line.split("JSON physics on udpin:")[1].split(",")[0].rsplit(":", 1)[1])
    side_port = int(line.split("side port on udpin:")[1].split()[0].rsplit(":", 1)[1])
    return proc, json_port, side_port


@pytest.mark.e2e
def test_the_command_flies_a_scripted_arducopter_and_ftc_inject_fails_a_motor(tmp_path):
    proc, json_port, side_port = start("--no-noise", "--esc-telemetry-hz", "20", "--log-dir", str(tmp_path))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.settimeout(5.0)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.settimeout(0.0)
    try:
        frame = 0

        def fly(seconds: float, pwm) -> dict:
            nonlocal frame
            for _ in range(round(seconds * 1200)):
                peer.sendto(encode_servo(1200, frame, pwm), ("127.0.0.1", json_port))
                data = peer.recv(65535)
                frame += 1
            assert data.startswith(b"\n") and data.endswith(b"\n")
            return json.loads(data)

        assert fly(0.1, [1000] * 8)["imu"]["accel_body"] == pytest.approx([0, 0, -G], abs=1e-9)
        peer.sendto(b"\x00" * 40, ("127.0.0.1", json_port))  # bad magic: no answer, no step
        climb = fly(0.5, [pwm_for(0.6)] * 8)
        assert climb["timestamp"] == pytest.approx(0.6, abs=1e-6) and climb["position"][2] < -0.1
        done = subprocess.run([sys.executable, "-m", "ftc_service.cli", "inject", "--motor", "6", "--connect",
                               f"udpout:127.0.0.1:{side_port}", "--json"], capture_output=True, text=True,
                              timeout=30, cwd=REPO, env={**os.environ})
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout)["result"] == "accepted"
        gcs.sendto(gcs_heartbeat(), ("127.0.0.1", side_port))  # read between the next servo packets
        fly(1.0, [pwm_for(0.45)] * 8)
        raw = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            try:
                raw.append(gcs.recv(65535))
            except BlockingIOError:
                if messages(raw, "ESC_TELEMETRY_5_TO_8"):
                    break
                time.sleep(0.01)
        second = messages(raw, "ESC_TELEMETRY_5_TO_8")
        first = messages(raw, "ESC_TELEMETRY_1_TO_4")
        assert first and second
        rpm = list(first[-1].rpm) + list(second[-1].rpm)
        assert rpm[ORDER.index(6)] < 0.05 * max(rpm)
    finally:
        peer.close()
        gcs.close()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    # open loop on seven rotors the scripted vehicle tips over: the crash verdict is ftc sitl's (exit 1)
    assert proc.returncode == 1 and "the vehicle crashed (tilt)" in err, err
    summary = json.loads(err.split("ftc sitl: stopped ", 1)[1].splitlines()[0])
    assert summary["json"]["bad_magic"] == 1 and summary["json"]["frames"] == 1920 and summary["faults_accepted"] == 1
    assert summary["crashed"] is True and summary["t_s"] == pytest.approx(1.6, abs=1e-5)
    truth = read_truth(tmp_path / "truth.jsonl")
    faults = [r for r in truth if r["kind"] == "fault_injected"]
    assert [(r["motor"], r["source"], r["t_s"]) for r in faults] == [(6, "mavlink", pytest.approx(0.6, abs=1e-5))]
    assert [r["kind"] for r in truth] == ["takeoff", "fault_injected", "crash", "sitl_stopped"]
    assert (tmp_path / "state.csv").read_text().count("\n") > 100


@pytest.mark.e2e
def test_the_command_refuses_an_airframe_without_an_ardupilot_section(tmp_path):
    text = (REPO / "mixers" / "airframes" / "coax_octo_paper.toml").read_text()
    bare = tmp_path / "bare.toml"
    bare.write_text(text.split("[ardupilot]")[0])
    out = subprocess.run([sys.executable, "-m", "sitl.cli", "--ardupilot-json", "--airframe", str(bare),
                          "--json-listen", "udpin:127.0.0.1:0", "--listen", "udpin:127.0.0.1:0"],
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert out.returncode == 2 and "no [ardupilot] section" in out.stderr


def test_the_server_replies_to_the_sender_and_an_arducopter_restart_keeps_the_side_ports_peers():
    from sitl.ardupilot_json.server import JsonServer

    json_sock, side_sock = MemorySock(), MemorySock()
    phys = physics()
    server = JsonServer(phys, json_sock, lambda plant: SidePort(plant, side_sock, esc_hz=100.0, clock=lambda: 0.0))
    gcs = ("127.0.0.1", 5000)
    server.side.handle_datagram(gcs_heartbeat(), gcs)
    ardupilot = ("127.0.0.1", 41000)
    for frame in range(120):
        server.handle_json(encode_servo(1200, frame, [pwm_for(0.35)] * 8), ardupilot)
    assert len(json_sock.sent) == 120 and json.loads(json_sock.sent[-1])["timestamp"] == pytest.approx(0.1, abs=1e-6)
    # 100 Hz from 0.01 s to 0.0999999 s (120 frames of 833 333 ns), and one at the hello
    assert len(messages(side_sock.sent, "ESC_TELEMETRY_1_TO_4")) == 9 + 1
    old_side = server.side
    side_sock.sent.clear()
    for frame in range(120):  # frame counts from 0 again: ArduPilot restarted
        server.handle_json(encode_servo(1200, frame, [pwm_for(0.35)] * 8), ardupilot)
    assert server.side is not old_side and server.side.plant is phys.plant and phys.counters["restarts"] == 1
    assert gcs in server.side.port.peers and len(messages(side_sock.sent, "ESC_TELEMETRY_1_TO_4")) == 9
    assert server.physics.plant.t_s == pytest.approx(0.1, abs=1e-6)
    server.handle_json(b"junk", ardupilot)  # dropped: no reply
    assert len(json_sock.sent) == 240 and server.summary()["json"]["bad_magic"] == 1


def test_a_motor_output_dropping_to_no_thrust_is_a_truth_record_in_plant_time(tmp_path):
    # The moment a switched mixer takes a motor out (its PWM at MOT_SPIN_MIN while the
    # others fly) is recorded once per drop, in plant time and in airframe numbering.
    logs = RunLogs(tmp_path)
    phys = physics(logs=logs)
    peer = Peer(phys)
    idle = int(ThrustCurve().pwm_from_thrust(0.0))
    peer.run(0.1, [1000] * 8)                                  # disarmed: all at the bottom, no record
    peer.run(0.1, [pwm_for(0.5)] * 8)
    t_drop = phys.plant.t_s
    out = [pwm_for(0.5)] * 8
    out[4] = idle                                              # ArduPilot motor 5 = airframe motor 6
    peer.run(0.1, out)
    peer.run(0.1, out)                                         # still idle: no second record
    logs.close()
    records = [r for r in read_truth(tmp_path / "truth.jsonl") if r["kind"] == "motor_output_idle"]
    assert [(r["motor"], r["ardupilot_motor"]) for r in records] == [(6, 5)]
    assert records[0]["t_s"] == pytest.approx(t_drop, abs=1e-6)
