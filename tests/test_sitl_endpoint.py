"""Conformance of `ftc sitl` as a MAVLink vehicle, with client code in this test process
talking to the SITL in a separate process over 127.0.0.1."""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav
from pymavlink.generator.mavcrc import x25crc

from sitl.plant import Plant
from sitl.scenario import load_scenario
from sitl.truth import RunLogs, read_truth

pytestmark = pytest.mark.e2e
HOVER = 0.4
REPO = Path(__file__).resolve().parents[1]


def start_sitl(*extra: str, log_dir: Path | None = None) -> tuple[subprocess.Popen, int]:
    cmd = [sys.executable, "-m", "sitl.cli", "--listen", "udpin:127.0.0.1:0", *extra]
    if log_dir is not None:
        cmd += ["--log-dir", str(log_dir)]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=REPO)
    line = proc.stderr.readline()
    assert "listening on udpin:" in line, line
    return proc, int(line.split("listening on udpin:")[1].split()[0].rsplit(":", 1)[1])


def stop_sitl(proc: subprocess.Popen) -> tuple[int, str]:
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    return proc.returncode, err


class Client:
    """A minimal ground station: one UDP socket, pymavlink for packing and parsing."""

    def __init__(self, port: int, sysid: int = 255) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(("127.0.0.1", port))
        self.link = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.link.robust_parsing = True

    def send(self, msg) -> None:
        self.sock.send(msg.pack(self.link))

    def recv(self, timeout: float = 1.0, until=None) -> list:
        """Messages until ``until(msg)`` is true or ``timeout`` s have passed."""
        out = []
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return out
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                return out
            self.link.buf, self.link.buf_index = bytearray(), 0
            for m in self.link.parse_buffer(data) or []:
                m._raw = data
                out.append(m)
                if until is not None and until(m):
                    return out

    def hello(self) -> list:
        self.send(self.link.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        return self.recv(0.5)

    def step(self, n: int, controls=(HOVER,) * 8, settle: float = 0.05) -> list:
        """Send ``n`` motor commands, each waiting for the period's ATTITUDE.

        ``controls`` is one command (8,) for all, or one row per command (n, 8).
        """
        msgs = []
        rows = np.broadcast_to(np.asarray(controls, dtype=float), (n, 8))
        for row in rows:
            self.sock.send(self.link.set_actuator_control_target_encode(0, 0, 1, 1, row.tolist()).pack(self.link))
            msgs += self.recv(2.0, until=lambda m: m.get_type() == "ATTITUDE")
        msgs += self.recv(settle) if settle > 0 else []
        return msgs

    def command(self, command: int, *params: float, target=(1, 1), confirmation: int = 0):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.link.command_long_encode(*target, command, confirmation, *p))
        got = self.recv(1.0, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
        acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == command]
        return acks[-1].result if acks else None

    def param(self, name: str) -> float | None:
        self.send(self.link.param_request_read_encode(1, 1, name.encode(), -1))
        got = self.recv(1.0, until=lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name)
        values = [m.param_value for m in got if m.get_type() == "PARAM_VALUE" and m.param_id == name]
        return values[-1] if values else None


def esc_status(raw: bytes) -> tuple[int, int, list[int]] | None:
    """Decode an ESC_STATUS packet by hand (pymavlink's common lacks it), CRC_EXTRA from the spec."""
    if raw[0] != 0xFD or (raw[7] | raw[8] << 8 | raw[9] << 16) != 291:
        return None
    crc = x25crc(b"ESC_STATUS ")
    for ftype, name, n in [("uint64_t", "time_usec", 0), ("int32_t", "rpm", 4), ("float", "voltage", 4),
                           ("float", "current", 4), ("uint8_t", "index", 0)]:
        crc.accumulate_str(ftype + " ")
        crc.accumulate_str(name + " ")
        if n:
            crc.accumulate([n])
    extra = (crc.crc & 0xFF) ^ (crc.crc >> 8)
    length = raw[1]
    check = x25crc(raw[1:10 + length])
    check.accumulate([extra])
    assert check.crc == struct.unpack("<H", raw[10 + length:12 + length])[0]
    fields = struct.unpack("<Q4i4f4fB", raw[10:10 + length].ljust(57, b"\0"))
    return fields[-1], fields[0], list(fields[1:5])


def count(msgs, kind: str) -> int:
    return sum(1 for m in msgs if m.get_type() == kind)


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("sitl")
    proc, port = start_sitl("--lockstep", "--seed", "3", log_dir=log_dir)
    yield proc, port, log_dir
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def test_heartbeat_first_frame_and_stream_rates(sitl):
    _, port, _ = sitl
    client = Client(port)
    first = client.hello()
    beats = [m for m in first if m.get_type() == "HEARTBEAT"]
    assert beats and beats[0].type == mav.MAV_TYPE_OCTOROTOR
    assert beats[0].get_srcSystem() == 1 and beats[0].get_srcComponent() == 1
    assert {"ATTITUDE", "LOCAL_POSITION_NED", "HIGHRES_IMU"} <= {m.get_type() for m in first}
    t0 = [m.time_boot_ms for m in first if m.get_type() == "ATTITUDE"][0]
    msgs = client.step(200)  # one simulated second
    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    assert len(att) == 200
    assert [m.time_boot_ms for m in att] == [t0 + 5 * (k + 1) for k in range(200)]
    assert count(msgs, "LOCAL_POSITION_NED") == 50 and count(msgs, "HIGHRES_IMU") == 50
    esc = [esc_status(m._raw) for m in msgs if esc_status(m._raw)]
    assert len(esc) == 200 and sorted({e[0] for e in esc}) == [0, 4]
    imu = [m for m in msgs if m.get_type() == "HIGHRES_IMU"]
    assert all(m.time_usec % 20000 == 0 for m in imu)
    assert abs(imu[-1].zacc + 9.81) < 1.0  # resting on the ground: specific force -g


def test_set_message_interval_changes_and_stops_a_stream(sitl):
    _, port, _ = sitl
    client = Client(port)
    client.hello()
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 291, 20000) == mav.MAV_RESULT_ACCEPTED
    msgs = client.step(200)
    assert sum(1 for m in msgs if esc_status(m._raw)) == 100
    assert client.param("SITL_ESC_HZ") == pytest.approx(50.0)
    # a controller is attached (this client's steps): its streams cannot be stopped or starved
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 32, -1) == mav.MAV_RESULT_DENIED
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 100000) == mav.MAV_RESULT_DENIED
    assert count(client.step(40), "LOCAL_POSITION_NED") == 10
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 105, -1) == mav.MAV_RESULT_ACCEPTED
    assert count(client.step(40), "HIGHRES_IMU") == 0
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 105, 0) == mav.MAV_RESULT_ACCEPTED  # default
    assert count(client.step(40), "HIGHRES_IMU") == 10
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 291, 0) == mav.MAV_RESULT_ACCEPTED
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 147, 1000) == mav.MAV_RESULT_DENIED  # no such stream


def test_commands_get_acks_and_the_parameter_protocol_works(sitl):
    _, port, log_dir = sitl
    client = Client(port)
    client.hello()
    assert client.command(mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_UNSUPPORTED
    assert client.command(mav.MAV_CMD_INJECT_FAILURE, 102, 1, 3) == mav.MAV_RESULT_UNSUPPORTED  # not a motor
    assert client.command(mav.MAV_CMD_INJECT_FAILURE, 101, 3, 3) == mav.MAV_RESULT_UNSUPPORTED  # garbage type
    assert client.command(mav.MAV_CMD_INJECT_FAILURE, 101, 1, 9) == mav.MAV_RESULT_DENIED       # no motor 9
    assert client.command(mav.MAV_CMD_INJECT_FAILURE, 101, 5, 3, 1.5) == mav.MAV_RESULT_DENIED  # eff > 1
    client.send(client.link.param_request_list_encode(1, 1))
    values = [m for m in client.recv(0.5) if m.get_type() == "PARAM_VALUE"]
    names = [m.param_id for m in values]
    assert len(names) == values[0].param_count and sorted(m.param_index for m in values) == list(range(len(names)))
    assert {"SITL_INJECT_EN", "SITL_CTRL_DT", "SITL_ESC_HZ", "STAT_BAD_PKT"} <= set(names)
    assert client.param("SITL_CTRL_DT") == pytest.approx(0.005)
    assert client.param("SITL_SEED") == 3.0
    client.send(client.link.param_set_encode(1, 1, b"SITL_SEED", 9.0, mav.MAV_PARAM_TYPE_REAL32))
    assert client.param("SITL_SEED") == 3.0  # read-only
    client.send(client.link.param_set_encode(1, 1, b"SITL_INJECT_EN", 0.0, mav.MAV_PARAM_TYPE_REAL32))
    assert client.param("SITL_INJECT_EN") == 0.0
    assert client.command(mav.MAV_CMD_INJECT_FAILURE, 101, 1, 3) == mav.MAV_RESULT_DENIED
    client.send(client.link.param_set_encode(1, 1, b"SITL_INJECT_EN", 1.0, mav.MAV_PARAM_TYPE_REAL32))
    assert client.param("SITL_INJECT_EN") == 1.0


def test_fault_applied_at_the_commanded_simulated_time(sitl):
    _, port, log_dir = sitl
    client = Client(port)
    client.hello()
    now = client.param("SITL_TIME_S")
    at = round(now + 0.1234, 4)
    at32 = struct.unpack("<f", struct.pack("<f", at))[0]
    assert client.command(mav.MAV_CMD_INJECT_FAILURE, 101, 5, 3, 0.25, at32, at - at32) == mav.MAV_RESULT_ACCEPTED
    assert client.command(mav.MAV_CMD_INJECT_FAILURE, 101, 1, 7) == mav.MAV_RESULT_ACCEPTED  # now
    client.step(40)
    records = [r for r in read_truth(log_dir / "truth.jsonl") if r["kind"] == "fault_injected"]
    partial = [r for r in records if r["motor"] == 3][0]
    assert partial["t_s"] == at and partial["source"] == "mavlink" and partial["effectiveness"] == 0.25
    off = [r for r in records if r["motor"] == 7][0]
    assert off["t_s"] == pytest.approx(now, abs=1e-5) and off["type"] == "off"  # param is float32
    assert client.command(mav.MAV_CMD_INJECT_FAILURE, 101, 0, 7) == mav.MAV_RESULT_ACCEPTED  # clears
    client.step(1)
    assert read_truth(log_dir / "truth.jsonl")[-1]["kind"] == "fault_cleared"


def test_garbage_and_foreign_messages_are_counted_and_ignored(sitl):
    _, port, _ = sitl
    client = Client(port)
    client.hello()
    bad0, other0 = client.param("STAT_BAD_PKT"), client.param("STAT_NOT_US")
    rng = np.random.default_rng(5)
    for k in range(5):
        client.sock.send(rng.integers(0, 256, 20 + 10 * k, dtype=np.uint8).tobytes())
    good = client.link.set_actuator_control_target_encode(0, 0, 1, 1, [HOVER] * 8).pack(client.link)
    client.sock.send(good[:-1] + bytes([good[-1] ^ 0xFF]))  # bad CRC: no step
    client.send(client.link.command_long_encode(7, 1, mav.MAV_CMD_INJECT_FAILURE, 0, 101, 1, 3, 0, 0, 0, 0))
    client.send(client.link.set_actuator_control_target_encode(0, 0, 7, 1, [1.0] * 8))
    time.sleep(0.2)
    t_before = client.param("SITL_TIME_S")
    assert client.param("STAT_BAD_PKT") == bad0 + 6
    assert client.param("STAT_NOT_US") == other0 + 2
    msgs = client.step(3)
    assert count(msgs, "ATTITUDE") == 3 and client.param("SITL_TIME_S") == pytest.approx(t_before + 0.015)


def test_sigterm_stops_cleanly_with_the_counters_logged(sitl):
    proc, port, log_dir = sitl
    Client(port).step(2)
    code, err = stop_sitl(proc)
    assert code == 0
    assert "ftc sitl: stopped" in err
    last = read_truth(log_dir / "truth.jsonl")[-1]
    assert last["kind"] == "sitl_stopped" and last["bad_datagrams"] >= 6 and last["not_for_us"] >= 2
    lines = (log_dir / "state.csv").read_text().splitlines()
    assert float(lines[-1].split(",")[0]) > 1.0


def test_sigint_stops_cleanly_and_heartbeats_come_at_1_hz(tmp_path):
    """Started with --esc-telemetry-hz 0: streams but no rpm; HEARTBEAT once a wall second."""
    proc, port = start_sitl("--lockstep", "--esc-telemetry-hz", "0", log_dir=tmp_path)
    try:
        client = Client(port)
        client.hello()
        msgs = client.step(50)
        assert count(msgs, "ATTITUDE") == 50 and count(msgs, "HIGHRES_IMU") == 12
        assert not any(esc_status(m._raw) for m in msgs)
        assert client.param("SITL_ESC_HZ") == 0.0
        t0 = time.monotonic()
        beats = [m for m in client.recv(2.5) if m.get_type() == "HEARTBEAT"]
        assert time.monotonic() - t0 >= 2.4
        assert 2 <= len(beats) <= 3 and all(b.type == mav.MAV_TYPE_OCTOROTOR for b in beats)
        assert client.param("SITL_TIME_S") == pytest.approx(0.25)  # lockstep: frozen meanwhile
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "ftc sitl: stopped" in err and "Traceback" not in err
    last = read_truth(tmp_path / "truth.jsonl")[-1]
    assert last["kind"] == "sitl_stopped" and last["motor_commands"] == 50 and not last["crashed"]


def test_a_crash_is_reported_and_the_run_exits_1(tmp_path):
    """Full thrust for 0.6 s, then motors off: the vehicle falls back far faster than 2 m/s."""
    proc, port = start_sitl("--lockstep", "--no-noise", log_dir=tmp_path)
    try:
        client = Client(port)
        client.hello()
        client.step(120, (1.0,) * 8, settle=0)
        texts, beats = [], []
        for _ in range(1000):
            msgs = client.step(1, (0.0,) * 8, settle=0)
            texts += [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
            if texts:
                break
        assert texts and texts[0].startswith("SITL: crashed (impact)")
        beats = [m for m in client.recv(1.5) if m.get_type() == "HEARTBEAT"]
        assert beats and beats[-1].system_status == mav.MAV_STATE_EMERGENCY
    finally:
        code, err = stop_sitl(proc)
    assert code == 1 and "the vehicle crashed (impact)" in err
    crash = [r for r in read_truth(tmp_path / "truth.jsonl") if r["kind"] == "crash"]
    assert len(crash) == 1 and crash[0]["reason"] == "impact" and crash[0]["speed_m_s"] > 2.0


def _commands(n: int) -> np.ndarray:
    """A fixed, varied command sequence: take off, climb and yaw back and forth."""
    k = np.arange(n)[:, None]
    spin = np.array([-1, 1, 1, -1, -1, 1, 1, -1])
    return 0.5 + 0.05 * np.sin(0.02 * k) + 0.02 * spin * np.sin(0.05 * k)


def test_lockstep_runs_are_deterministic_and_match_the_in_process_plant(tmp_path):
    n, at = 300, 1.2345
    commands = _commands(n)
    for run in ("a", "b"):
        proc, port = start_sitl("--lockstep", "--seed", "4", log_dir=tmp_path / run)
        client = Client(port)
        client.hello()
        at32 = struct.unpack("<f", struct.pack("<f", at))[0]
        assert client.command(mav.MAV_CMD_INJECT_FAILURE, 101, 5, 6, 0.9, at32, at - at32) == mav.MAV_RESULT_ACCEPTED
        client.step(n, commands)
        assert stop_sitl(proc)[0] == 0
    plant = Plant("coax_octo_paper", seed=4)
    logs = RunLogs(tmp_path / "in_process").attach(plant)
    plant.schedule_fault(at, 6, "partial", np.float32(0.9).item(), source="mavlink")
    for c in commands.astype(np.float32):  # MAVLink carries float32
        plant.set_command(c)
        plant.advance(0.005)
        logs.sample(plant)
    logs.close()
    a, b, ref = ((tmp_path / d / "state.csv").read_text() for d in ("a", "b", "in_process"))
    assert a == b
    assert a == ref
    faults = [r for r in read_truth(tmp_path / "a" / "truth.jsonl") if r["kind"] == "fault_injected"]
    assert [(r["t_s"], r["motor"]) for r in faults] == [(at, 6)]


def test_realtime_follows_the_wall_clock_and_the_esc_failsafe_stops_the_motors(tmp_path):
    proc, port = start_sitl("--realtime", "--command-timeout", "0.3", "--no-noise", log_dir=tmp_path)
    try:
        client = Client(port)
        client.hello()
        client.send(client.link.set_actuator_control_target_encode(0, 0, 1, 1, [0.39] * 8))
        first = client.recv(1.0, until=lambda m: m.get_type() == "ATTITUDE")
        t_wall, t_sim0 = time.monotonic(), first[-1].time_boot_ms / 1e3
        for _ in range(30):
            client.send(client.link.set_actuator_control_target_encode(0, 0, 1, 1, [0.39] * 8))
            client.recv(0.02)
        msgs = client.recv(1.0)  # no commands: the failsafe fires after 0.3 s
        elapsed = time.monotonic() - t_wall
        t_sim = max(m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE") / 1e3 - t_sim0
        assert abs(t_sim - elapsed) < 0.25  # generous: the machine may be loaded
        rpm = [e[2] for e in (esc_status(m._raw) for m in msgs) if e]
        assert max(rpm[0]) > 1000 or max(rpm[1]) > 1000
        assert max(rpm[-1]) == 0 and max(rpm[-2]) == 0
    finally:
        assert stop_sitl(proc)[0] == 0
    kinds = [r["kind"] for r in read_truth(tmp_path / "truth.jsonl")]
    assert "esc_failsafe" in kinds


def _ftc(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ftc_service.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env={**os.environ})


def test_ftc_inject_at_waits_for_vehicle_time(tmp_path):
    proc, port = start_sitl("--lockstep", log_dir=tmp_path)
    stop = threading.Event()
    vehicle_t = [0.0]

    def fly():
        client = Client(port, sysid=200)
        client.hello()
        while not stop.is_set() and vehicle_t[0] < 5.0:
            att = [m for m in client.step(1, settle=0) if m.get_type() == "ATTITUDE"]
            vehicle_t[0] = att[-1].time_boot_ms / 1e3
            time.sleep(0.0005)

    flyer = threading.Thread(target=fly, daemon=True)
    flyer.start()
    try:
        done = _ftc("inject", "--motor", "6", "--type", "prop_loss", "--at", "0.75",
                    "--connect", f"udpout:127.0.0.1:{port}", "--json")
        assert done.returncode == 0, done.stderr
        outcome = json.loads(done.stdout)
        assert outcome["result"] == "accepted" and outcome["vehicle_t_s"] < 0.75
        deadline = time.monotonic() + 10
        while vehicle_t[0] < 1.0 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        stop.set()
        flyer.join(5)
        stop_sitl(proc)
    faults = [r for r in read_truth(tmp_path / "truth.jsonl") if r["kind"] == "fault_injected"]
    assert [(r["t_s"], r["motor"], r["type"], r["source"]) for r in faults] == [(0.75, 6, "prop_loss", "mavlink")]


def test_ftc_inject_reports_denied_no_answer_and_bad_usage(tmp_path):
    proc, port = start_sitl("--lockstep", "--no-inject")
    try:
        denied = _ftc("inject", "--motor", "2", "--connect", f"udpout:127.0.0.1:{port}")
        assert denied.returncode == 1 and "DENIED" in denied.stderr and "SITL_INJECT_EN" in denied.stderr
    finally:
        stop_sitl(proc)
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    nobody = _ftc("inject", "--motor", "2", "--timeout", "0.5", "--connect",
                  f"udpout:127.0.0.1:{silent.getsockname()[1]}")
    silent.close()
    assert nobody.returncode == 1 and "no COMMAND_ACK" in nobody.stderr
    nine = _ftc("inject", "--motor", "9")
    assert nine.returncode == 2 and "motor must be 1..8 on coax_octo_paper" in nine.stderr
    assert _ftc("inject", "--motor", "7", "--airframe", "hexa_x_pnpnpn").returncode == 2   # a hexacopter has 6
    assert _ftc("inject", "--motor", "1", "--type", "partial").returncode == 2


def test_bad_scenario_is_refused_with_exit_code_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nduration_s = 10\n[flight]\ntakeoff_s = 1\naltitude_m = 1\nland_s = 5\nwind = 3\n')
    done = subprocess.run([sys.executable, "-m", "sitl.cli", "--scenario", str(bad)], capture_output=True,
                          text=True, timeout=30, cwd=REPO)
    assert done.returncode == 2 and "unknown key" in done.stderr
    assert load_scenario("paper-iros2015").name == "paper-iros2015"


def test_listen_udpout_sends_first_and_takes_datagrams_from_its_peer_only(tmp_path):
    """--listen udpout:HOST:PORT (PX4 SITL style): the vehicle announces itself to a
    controller listening there; another sender's datagrams never reach it."""
    ctrl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctrl.bind(("127.0.0.1", 0))
    ctrl.settimeout(5.0)
    cmd = [sys.executable, "-m", "sitl.cli", "--lockstep", "--listen",
           f"udpout:127.0.0.1:{ctrl.getsockname()[1]}", "--log-dir", str(tmp_path)]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        line = proc.stderr.readline()
        assert "listening on udpin:" in line and "sending to udpout:" in line, line
        sitl_port = int(line.split("listening on udpin:")[1].split()[0].rsplit(":", 1)[1])
        rx = mav.MAVLink(None)
        data, addr = ctrl.recvfrom(65535)  # the vehicle spoke first
        beat = rx.parse_buffer(data)[0]
        assert beat.get_type() == "HEARTBEAT" and beat.custom_mode & 1 == 1  # lockstep
        link = mav.MAVLink(None, srcSystem=1, srcComponent=191)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
            stranger.sendto(link.set_actuator_control_target_encode(0, 0, 1, 1, [0.4] * 8).pack(link),
                            ("127.0.0.1", sitl_port))
        time.sleep(0.2)
        ctrl.sendto(link.set_actuator_control_target_encode(0, 0, 1, 1, [0.4] * 8).pack(link), addr)
        times = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and 5 not in times:
            for m in rx.parse_buffer(ctrl.recvfrom(65535)[0]) or []:
                if m.get_type() == "ATTITUDE":
                    times.append(m.time_boot_ms)
        assert times[-1] == 5  # one step: the controller's command only, not the stranger's
        code, err = stop_sitl(proc)
        assert code == 0 and '"motor_commands": 1' in err
    finally:
        if proc.poll() is None:
            proc.kill()
        ctrl.close()
