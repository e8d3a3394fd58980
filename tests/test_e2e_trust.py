"""End to end on loopback: the daemon hovers a realtime SITL at 1 m while packets that
forge the vehicle reach it; the SITL's truth says the vehicle kept its hover.

A small UDP forwarder sits between the daemon (``--connect udpout:127.0.0.1:FWD``) and
the SITL and relays both ways; it also sends the attack packets to the daemon from its
own address, which is the address the daemon hears the vehicle from. That models a
sender who forges the vehicle's ids and address: without signing the daemon cannot tell
it apart, so what protects the vehicle here is the daemon's checks alone. Bounded: each
run stops by itself at ``STOP_S`` of vehicle time (a few seconds of wall time).
"""

from __future__ import annotations

import csv
import os
import socket
import struct
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ftc_service.control.events import read_events
from ftc_service.harness.rig import ftc_argv, spawn, stop_all, wait_for_listen_port
from sitl.esc_status import pack_esc_status

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]
TAKEOFF_S, ATTACK_S, STOP_S = 2.5, 6.0, 8.5  # take-off once the daemon has started
HOVER_FROM_S = 5.5


def realtime_priority(pid: int) -> None:
    """SCHED_FIFO 10 for a process or thread of the rig where permitted (as the daemon's
    ``rt_priority``): on this shared machine, under the normal scheduler other
    processes delayed the relay, the vehicle or the daemon by 100-180 ms, and a
    command that late is, for the observer and the rpm channel, a disturbance."""
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(10))
    except (AttributeError, PermissionError, OSError):
        pass  # normal scheduling


class Forwarder(threading.Thread):
    """daemon <-> SITL UDP relay on one socket, which also injects packets to the daemon."""

    def __init__(self, sitl_port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.sitl = ("127.0.0.1", sitl_port)
        self.daemon_addr: tuple[str, int] | None = None
        self.vehicle_t_s = 0.0
        self.last_attitude: bytes | None = None
        self.stopped = threading.Event()

    def run(self) -> None:
        realtime_priority(threading.get_native_id())
        while not self.stopped.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            except OSError:
                return
            if addr == self.sitl:
                if self.daemon_addr is not None:
                    self.sock.sendto(data, self.daemon_addr)
                self._watch(data)
            else:
                self.daemon_addr = addr
                self.sock.sendto(data, self.sitl)

    def _watch(self, data: bytes) -> None:
        # ATTITUDE (id 30, MAVLink 2): time_boot_ms is the first payload field
        if len(data) >= 14 and data[0] == 0xFD and data[7] == 30 and data[8] == 0 and data[9] == 0:
            self.vehicle_t_s = struct.unpack_from("<I", data, 10)[0] / 1e3
            self.last_attitude = data

    def inject(self, packets: list[bytes], spacing_s: float = 0.002) -> None:
        for p in packets:
            self.sock.sendto(p, self.daemon_addr)
            time.sleep(spacing_s)

    def wait_vehicle_time(self, t_s: float, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.vehicle_t_s < t_s:
            assert time.monotonic() < deadline, f"vehicle time stuck at {self.vehicle_t_s}"
            time.sleep(0.01)

    def close(self) -> None:
        self.stopped.set()
        self.join(2.0)
        self.sock.close()


def forged(kind: str, fwd: Forwarder) -> tuple[list[bytes], dict[str, int]]:
    """The attack packets of one class (ids 1/1, as the vehicle) and what they must count."""
    v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    t_ms = round(fwd.vehicle_t_s * 1e3)
    out: list[bytes] = []

    def add(msg) -> None:
        out.append(msg.pack(v))
        v.seq = (v.seq + 1) % 256

    if kind == "clock":  # one far ahead each, and time_boot_ms near 2^32
        add(v.attitude_encode(t_ms + 100_000, 0, 0, 0, 0, 0, 0))
        add(v.attitude_encode(2**32 - 3, 0, 0, 0, 0, 0, 0))
        add(v.local_position_ned_encode(t_ms + 100_000, 0, 0, -1, 0, 0, 0))
        add(v.local_position_ned_encode(2**32 - 3, 0, 0, -1, 0, 0, 0))
        return out, {"quarantined": 2, "position_time": 2}
    if kind == "values":  # an absurd body rate (it raised out of the core), angles, a jump
        add(v.attitude_encode(t_ms + 2, 0, 0, 0, 1e10, 0, 0))
        add(v.attitude_encode(t_ms + 3, 0, 0, 0, 0, -3e38, 0))
        add(v.attitude_encode(t_ms + 4, 3.5, 2.0, 0, 0, 0, 0))
        # 50 ms ahead (within the clock's tolerance): newer than any real position that
        # reaches the daemon before it (50 Hz), so that only its jump is wrong
        add(v.local_position_ned_encode(t_ms + 50, 800.0, 0, -1, 0, 0, 0))
        return out, {"gyro_range": 2, "angle_range": 1, "position_jump": 1}
    if kind == "esc":  # three dozen ESC_STATUS saying motor 3 stopped, ahead and behind
        for k in range(18):
            t_s = fwd.vehicle_t_s + (50.0 + k if k % 2 else -2.0 - 0.01 * k)
            rpm = [2300, 2300, 0, 2300, 2300, 2300, 2300, 2300]
            out.append(pack_esc_status(v, t_s, 0, rpm[:4]))
            out.append(pack_esc_status(v, t_s, 4, rpm[4:]))
        return out, {"esc_time": 36}
    raise AssertionError(kind)


def max_altitude_error(state_csv: Path, t0: float, t1: float) -> float:
    with state_csv.open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if t0 <= float(r["t_s"]) <= t1]
    assert rows, "no state rows in the hover window"
    return max(abs(-float(r["z_m"]) - 1.0) for r in rows)


def fly_attacked(tmp_path: Path, attack, env: dict[str, str] | None = None, gcs: socket.socket | None = None):
    """Realtime SITL + forwarder + daemon hovering at 1 m; ``attack(fwd)`` at ATTACK_S."""
    sitl = spawn("ftc-sitl", ftc_argv("sitl", "--realtime", "--listen", "udpin:127.0.0.1:0",
                                      "--log-dir", str(tmp_path), "--stop-at", str(STOP_S + 0.2)), tmp_path)
    procs = [sitl]
    realtime_priority(sitl.popen.pid)
    fwd = None
    try:
        fwd = Forwarder(wait_for_listen_port(sitl))
        fwd.start()
        argv = ["run", "--connect", f"udpout:127.0.0.1:{fwd.port}", "--log-dir", str(tmp_path),
                "--stop-at", str(STOP_S)]
        if gcs is not None:
            argv += ["--gcs", f"udpout:127.0.0.1:{gcs.getsockname()[1]}"]
        # SCHED_FIFO where permitted, as for the vehicle and the relay (realtime_priority)
        env = {"FTC_FLIGHT__TAKEOFF_S": str(TAKEOFF_S), "FTC_FLIGHT__LAND_S": "60",
               "FTC_RT_PRIORITY": "10", **(env or {})}
        daemon = spawn("ftc-run", ftc_argv(*argv), tmp_path, env=env)
        procs.append(daemon)
        fwd.wait_vehicle_time(ATTACK_S)
        expected = attack(fwd)
        assert daemon.wait(30.0) == 0, daemon.stderr()[-3000:]
        sitl.wait(10.0)
    finally:
        stop_all(procs)
        if fwd is not None:
            fwd.close()
    assert "Traceback" not in daemon.stderr()
    events = read_events(tmp_path / "events.jsonl")
    assert not [e for e in events if e["kind"] in ("fault_isolated", "fault_detected", "telemetry_lost")]
    assert not [e for e in read_events(tmp_path / "truth.jsonl") if e["kind"] in ("crash", "esc_failsafe")]
    assert max_altitude_error(tmp_path / "state.csv", HOVER_FROM_S, STOP_S) <= 0.2
    return events[-1], expected


def test_forged_vehicle_packets_do_not_move_the_clock_poison_the_core_or_isolate(tmp_path):
    """The three classes of forged packets (:func:`forged`) in one flight, one after the
    other: each is counted under its own reason and nothing real is dropped."""
    def attack(fwd: Forwarder) -> dict[str, int]:
        expected: dict[str, int] = {}
        for kind in ("clock", "values", "esc"):
            packets, counts = forged(kind, fwd)
            fwd.inject(packets)
            expected.update(counts)
            time.sleep(0.1)
        time.sleep(0.2)  # and a replay of a real ATTITUDE, a fraction of a second later
        fwd.inject([fwd.last_attitude])
        return expected

    stopped, expected = fly_attacked(tmp_path, attack)
    assert stopped["kind"] == "stopped" and stopped["reason"].startswith("vehicle time reached")
    drops = stopped["input_drops"]
    for reason, n in expected.items():
        assert drops[reason] == n, (reason, drops)
    assert sum(drops.values()) == sum(expected.values()), drops  # nothing real was dropped
    assert stopped["core_errors"] == 0 and stopped["vehicle_reboots"] == 0
    assert stopped["vehicle_stale"] == 1    # the replay
    assert stopped["vehicle_lockstep"] is False
    assert stopped["vehicle_time_s"] == pytest.approx(STOP_S, abs=0.01)


def test_gcs_rate_requests_do_not_reach_the_vehicle_and_radio_fits_57600_baud(tmp_path):
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.05)
    ground = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    got: dict[str, object] = {}
    window: list[float] = []  # [A start, A end = B start... ] wall times of the two windows
    datagrams: list[tuple[int, bytes]] = []  # (window 1 = profile rates, 3 = after the requests)
    stop = threading.Event()

    def listen() -> None:  # parsed afterwards: the forwarder shares this process's GIL
        while not stop.is_set():
            try:
                data, addr = gcs.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            got["addr"] = addr
            datagrams.append((len(window), data))

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()

    def attack(fwd: Forwarder) -> dict:
        window.append(time.monotonic())  # 1 s of the radio profile's own rates
        time.sleep(1.0)
        window.append(time.monotonic())
        # MAVProxy "long SET_MESSAGE_INTERVAL 30 100000", then streams at 1 Hz (MAVSDK-style)
        for msg in (ground.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                               30, 100000, 0, 0, 0, 0, 0),
                    ground.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_ALL, 1, 1)):
            gcs.sendto(msg.pack(ground), got["addr"])
            ground.seq += 1
        time.sleep(0.2)
        window.append(time.monotonic())  # 1 s after the requests
        time.sleep(1.0)
        window.append(time.monotonic())
        return {}

    try:
        stopped, _ = fly_attacked(tmp_path, attack, env={"FTC_GCS_PROFILE": "radio"}, gcs=gcs)
    finally:
        stop.set()
        listener.join(2.0)
        gcs.close()
    # the vehicle's stream (200 Hz) is untouched: every period flown (the daemon started
    # before the take-off), none missed; at 10 Hz from ATTACK_S on it would lack 480
    assert stopped["missed_periods"] <= 5 and stopped["periods"] >= (STOP_S - TAKEOFF_S) / 0.005
    assert stopped["gcs_rate_requests"] == 2 and stopped["gcs_to_vehicle"] == 0
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    acks, attitude = [], {}
    for inside, data in datagrams:
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_ACK":
                acks.append((m.command, m.result, m.get_srcSystem(), m.get_srcComponent()))
            if m.get_type() == "ATTITUDE":
                attitude[inside] = attitude.get(inside, 0) + 1
    assert (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED, 1, 1) in acks
    a_s, b_s = window[1] - window[0], window[3] - window[2]
    assert 0.8 * 10 * a_s <= attitude.get(1, 0) <= 10 * a_s + 2  # the radio profile: 10 Hz
    assert attitude.get(3, 0) <= b_s + 2                          # the GCS asked for 1 Hz of everything
    rate_a = sum(len(d) for w, d in datagrams if w == 1) / a_s
    rate_b = sum(len(d) for w, d in datagrams if w == 3) / b_s
    print(f"GCS relay, radio profile, hover: {rate_a:.0f} B/s; after the 1 Hz requests {rate_b:.0f} B/s")
    assert rate_a < 5000 and rate_b < rate_a
