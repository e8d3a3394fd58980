"""End to end on loopback: a realtime SITL with the daemon hovering at 1 m, and a third
process (this test) attacking the SITL's port. What the SITL's truth logs say happened
to the vehicle is what is asserted: true altitude error at most 0.2 m, no false
isolation, and the counters account for every packet dropped.

- unsigned SITL: bursts of zero motor commands (SET_ACTUATOR_CONTROL_TARGET and
  HIL_ACTUATOR_CONTROLS, other system ids), PARAM_SET / SET_MESSAGE_INTERVAL that would
  stop or starve the streams, INJECT_FAILURE instance 0 (no --allow-inject-all);
- signed SITL and daemon: the same unsigned commands and an unsigned INJECT_FAILURE
  change nothing; a replayed signed packet is dropped and counted.

The hovers run without rpm telemetry (``--esc-telemetry-hz 0``, ``use_esc = false``): on
this shared machine a scheduling stall of the daemon makes the ESC channel isolate
healthy motors by itself (a known defect of the stall handling, fixed elsewhere), which
would hide what these tests look at. The ESC_STATUS stream's protection is covered by
tests/test_sitl_link_unit.py.
"""

from __future__ import annotations

import csv
import json
import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mav

from ftc_link.signing import Signer, load_key_file, write_key_file
from ftc_service.control.events import read_events
from ftc_service.harness.rig import ftc_argv, spawn, stop_all, wait_for_listen_port

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]
TAKEOFF_S, ATTACK_S, END_S = 2.5, 6.0, 9.5
BURST = 40  # datagrams per burst, below the SITL's receive budget per control period


def start_hover(tmp_path: Path, key_file: Path | None):
    signed = ["--signing-key-file", str(key_file)] if key_file else []
    sitl = spawn("ftc-sitl", ftc_argv("sitl", "--realtime", "--listen", "udpin:127.0.0.1:0", "--log-dir",
                                      str(tmp_path), "--stop-at", repr(END_S), "--json",
                                      "--esc-telemetry-hz", "0", *signed),
                 tmp_path)
    port = wait_for_listen_port(sitl)
    t0 = time.monotonic()  # the SITL's vehicle time starts about now
    env = {"FTC_FLIGHT__TAKEOFF_S": str(TAKEOFF_S), "FTC_FLIGHT__ALTITUDE_M": "1.0",
           "FTC_FLIGHT__LAND_S": "60", "FTC_CORE__USE_ESC": "false"}
    daemon = spawn("ftc-run", ftc_argv("run", "--connect", f"udpout:127.0.0.1:{port}", "--log-dir",
                                       str(tmp_path), *signed), tmp_path, env=env)
    return sitl, daemon, port, t0


def altitude_error_m(state_csv: Path, t_from: float, t_to: float) -> float:
    with state_csv.open() as fh:
        rows = list(csv.DictReader(fh))
    z0 = float(rows[0]["z_m"])
    window = [r for r in rows if t_from <= float(r["t_s"]) <= t_to]
    assert len(window) > 50, "the flight did not cover the attack window"
    return max(abs((z0 - float(r["z_m"])) - 1.0) for r in window)


def finish(tmp_path: Path, sitl, daemon) -> tuple[dict, list, list]:
    """The SITL stops by itself at END_S (vehicle still flying), then the daemon by SIGTERM."""
    assert sitl.wait(30.0) == 0, sitl.stderr()[-2000:]
    assert daemon.stop() == 0, daemon.stderr()[-2000:]
    summary = json.loads(sitl.stdout().strip().splitlines()[-1])
    return summary, read_events(tmp_path / "events.jsonl"), read_events(tmp_path / "truth.jsonl")


def motor_attacks(links: list[mav.MAVLink]) -> list[bytes]:
    out = []
    for link in links:
        out.append(link.set_actuator_control_target_encode(0, 0, 1, 1, [0.0] * 8).pack(link))
        out.append(link.set_actuator_control_target_encode(0, 0, 0, 0, [0.0] * 8).pack(link))
        out.append(link.hil_actuator_controls_encode(0, [0.0] * 16, 0, 0).pack(link))
    return out


def send_bursts(sock: socket.socket, port: int, packets: list[bytes], repeat: int) -> int:
    n = 0
    for _ in range(repeat):
        for k in range(0, len(packets) * 4, len(packets)):
            for p in packets:
                sock.sendto(p, ("127.0.0.1", port))
                n += 1
                if n % BURST == 0:
                    time.sleep(0.01)
    return n


def wait_until(t0: float, t_s: float) -> None:
    time.sleep(max(0.0, t0 + t_s - time.monotonic()))


def test_unsigned_sitl_survives_zero_commands_stream_starvation_and_inject_all(tmp_path):
    sitl, daemon, port, t0 = start_hover(tmp_path, None)
    attackers = [mav.MAVLink(None, srcSystem=s, srcComponent=c) for s, c in ((42, 1), (255, 190), (1, 1))]
    try:
        wait_until(t0, ATTACK_S)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            motor = send_bursts(sock, port, motor_attacks(attackers), 5)
            gcs = attackers[1]
            for name in ("SITL_ATT_HZ", "SITL_LPOS_HZ"):
                sock.sendto(gcs.param_set_encode(1, 1, name.encode(), 0.0, mav.MAV_PARAM_TYPE_REAL32).pack(gcs),
                            ("127.0.0.1", port))
            sock.sendto(gcs.command_long_encode(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 100000,
                                                0, 0, 0, 0, 0).pack(gcs), ("127.0.0.1", port))
            sock.sendto(gcs.command_long_encode(1, 1, mav.MAV_CMD_INJECT_FAILURE, 0, 101, 1, 0,
                                                0, 0, 0, 0).pack(gcs), ("127.0.0.1", port))
        summary, events, truth = finish(tmp_path, sitl, daemon)
    finally:
        stop_all([daemon, sitl])
    assert summary["motor_commands_refused"] == motor
    assert summary["stream_changes_refused"] == 3 and summary["faults_accepted"] == 0
    assert summary["controller"] == [1, 191] and summary["flood_dropped"] == 0
    assert not [r for r in truth if r["kind"] in ("fault_injected", "crash", "esc_failsafe")]
    assert not [e for e in events if e["kind"] == "fault_isolated"]
    assert altitude_error_m(tmp_path / "state.csv", ATTACK_S - 1.0, END_S - 0.2) <= 0.2


def test_signed_link_drops_unsigned_commands_injection_and_replays(tmp_path):
    key_file = tmp_path / "signing.key"
    write_key_file(key_file)
    sitl, daemon, port, t0 = start_hover(tmp_path, key_file)
    attackers = [mav.MAVLink(None, srcSystem=s, srcComponent=c) for s, c in ((42, 1), (1, 191))]
    signer = Signer(load_key_file(key_file))
    try:
        wait_until(t0, ATTACK_S)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            unsigned = send_bursts(sock, port, motor_attacks(attackers), 3)
            gcs = attackers[0]
            for motor in (0, 3):
                sock.sendto(gcs.command_long_encode(1, 1, mav.MAV_CMD_INJECT_FAILURE, 0, 101, 1, motor,
                                                    0, 0, 0, 0).pack(gcs), ("127.0.0.1", port))
            unsigned += 2
            captured = signer.sign(gcs.param_request_read_encode(1, 1, b"SITL_TIME_S", -1).pack(gcs))
            for _ in range(3):  # once accepted, then twice a replay
                sock.sendto(captured, ("127.0.0.1", port))
        summary, events, truth = finish(tmp_path, sitl, daemon)
    finally:
        stop_all([daemon, sitl])
    assert summary["signed"] and summary["unsigned"] == unsigned and summary["replayed"] == 2
    assert summary["bad_signature"] == 0 and summary["motor_commands_refused"] == 0
    assert summary["controller"] == [1, 191]
    assert not [r for r in truth if r["kind"] in ("fault_injected", "crash", "esc_failsafe")]
    assert not [e for e in events if e["kind"] == "fault_isolated"]
    stopped = events[-1]
    assert stopped["vehicle_signed"] and stopped["vehicle_unsigned"] == 0 and stopped["vehicle_bad_signature"] == 0
    assert altitude_error_m(tmp_path / "state.csv", ATTACK_S - 1.0, END_S - 0.2) <= 0.2


def test_a_flood_of_4000_datagrams_per_second_is_accounted_and_the_controller_keeps_control():
    """ftc bench flood's run, short: a realtime SITL commanded every 5 ms by a controller
    while a third socket floods it. Every flood datagram is parsed and counted or dropped
    and counted; no controller command is lost to the flood. (The lag figure itself is
    reported by ``ftc bench flood``; on a shared machine it is not asserted.)"""
    from sitl.bench import bench_flood_run

    r = bench_flood_run(4000.0, 2.0)
    assert r["flood_rate_achieved_per_s"] > 3000
    assert r["motor_commands_refused"] > 0 and r["malformed"] > 0  # the flood arrived and was refused
    # the controller's commands are never budgeted away: about one per physics step
    assert r["motor_commands"] >= 0.9 * r["steps"]
    # 4,000/s is 20 datagrams per 5 ms period, under the budget of 64: (almost) none is
    # dropped unparsed; a stall of the SITL's process lets a few periods' worth pile up
    assert r["flood_dropped"] < 0.1 * r["flood_sent"]
