"""End to end with real processes over loopback (127.0.0.1 only, ports from the OS).

- ``ftc demo``'s rig (SITL lockstep + daemon + ``ftc inject`` processes) flies the
  paper's scenario and agrees with ``ftc simulate`` for the same seed;
- a raw pymavlink client on the GCS link sees the daemon's HEARTBEAT and STATUSTEXT and
  injects a failure through it that reaches the SITL;
- garbage and foreign datagrams to the daemon are counted; after SIGTERM events.jsonl
  and flight.tlog are complete and flight.tlog parses with pymavlink.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ftc_service.control.events import read_events
from ftc_service.harness.demo import fly_lockstep
from ftc_service.harness.rig import ftc_argv, spawn, stop_all, wait_for_listen_port
from ftc_service.harness.simulate import run_simulation

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]
PERIOD_S = 0.005


def tlog_messages(path: Path) -> list:
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    return out


@pytest.mark.parametrize("scenario", ["paper-iros2015", "paper-no-esc"])
def test_paper_flight_over_mavlink_agrees_with_simulate(tmp_path, scenario):
    run = fly_lockstep(scenario, tmp_path / "demo", timeout_s=180.0, log=lambda line: None)
    s = run.summary
    assert all(i["rc"] == 0 and i.get("result") == "accepted" for i in run.injections)
    assert run.exit_codes["ftc-run"] == 0 and run.exit_codes["ftc-sitl"] == 0
    assert s["survived"] and not s["crashed"] and s["landed"]
    assert [f["motor"] for f in s["faults"]] == [6, 2, 4, 8]
    assert all(f["correct"] for f in s["faults"]) and s["wrong_isolations"] == 0
    assert s["false_alarms"] == 0 and run.ok
    truth = read_events(tmp_path / "demo" / "truth.jsonl")
    injected = [r for r in truth if r["kind"] == "fault_injected"]
    assert [r["source"] for r in injected] == ["mavlink"] * 4  # by MAVLink, not the scenario
    assert [r["t_s"] for r in injected] == pytest.approx([33.73, 41.05, 49.2, 57.6], abs=1e-9)

    ref = run_simulation(scenario, tmp_path / "simulate")
    assert [f["isolated_motor"] for f in s["faults"]] == [f["isolated_motor"] for f in ref["faults"]]
    assert [f["channel"] for f in s["faults"]] == [f["channel"] for f in ref["faults"]]
    for ours, theirs in zip(s["faults"], ref["faults"]):
        assert abs(ours["latency_s"] - theirs["latency_s"]) <= PERIOD_S + 1e-9

    # the flight log: every ATTITUDE seen and every command sent, parseable by pymavlink
    stopped = run.daemon_stats
    msgs = tlog_messages(tmp_path / "demo" / "flight.tlog")
    assert sum(m.get_type() == "ATTITUDE" for m in msgs) == stopped["periods"] == 15001
    assert sum(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for m in msgs) >= stopped["periods"]
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert "FTC: motor 8 failed, mixer {2,4,6,8} active" in texts
    assert stopped["missed_periods"] == 0 and stopped["vehicle_malformed"] == 0
    # the vehicle link was signed (ftc demo's default) by SITL, daemon and injectors alike
    assert (tmp_path / "demo" / "signing.key").is_file() and s["mode"].endswith(", signed")
    assert stopped["vehicle_signed"] and stopped["vehicle_unsigned"] == 0
    assert stopped["vehicle_bad_signature"] == stopped["vehicle_replayed"] == 0
    assert run.sitl_stats["signed"] and run.sitl_stats["unsigned"] == run.sitl_stats["bad_signature"] == 0
    # flight.tlog holds what the vehicle sent as received (signed) and the daemon's own
    # packets as packed (the link signs them on the way out)
    assert all(m.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED for m in msgs if m.get_type() == "ATTITUDE")


def no_marker(data: bytes) -> bytes:
    """Random bytes without a MAVLink start marker: exactly one malformed datagram."""
    return data.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")


def _free_udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    return sock


def test_gcs_client_sees_reports_and_injects_a_failure_through_the_daemon(tmp_path):
    """Realtime SITL (a person at a ground station): heartbeat, inject, ACK, STATUSTEXT."""
    gcs = _free_udp_socket()
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    ground = mavlink.MAVLink(None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
    sitl = spawn("ftc-sitl", ftc_argv("sitl", "--realtime", "--listen", "udpin:127.0.0.1:0",
                                      "--log-dir", str(tmp_path)), tmp_path)
    procs = [sitl]
    seen = {"service_heartbeat": False, "vehicle_heartbeat": False, "ack": None, "text": None}
    injected_at = None
    try:
        port = wait_for_listen_port(sitl)
        env = {"FTC_FLIGHT__TAKEOFF_S": "1.5", "FTC_FLIGHT__LAND_S": "40", "FTC_GCS_ALLOW_INJECT": "true"}
        daemon = spawn("ftc-run", ftc_argv("run", "--connect", f"udpout:127.0.0.1:{port}", "--gcs",
                                           f"udpout:127.0.0.1:{gcs.getsockname()[1]}",
                                           "--log-dir", str(tmp_path)), tmp_path, env=env)
        procs.append(daemon)
        daemon_addr, vehicle_t = None, 0.0
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and daemon.poll() is None:
            try:
                data, addr = gcs.recvfrom(65535)
            except socket.timeout:
                continue
            daemon_addr = addr
            for m in parser.parse_buffer(data) or []:
                ids = (m.get_srcSystem(), m.get_srcComponent())
                kind = m.get_type()
                # the daemon speaks for the vehicle as its autopilot (1/1, PX4's conventions);
                # the SITL's own heartbeat (MAV_AUTOPILOT_GENERIC) is not relayed
                if kind == "HEARTBEAT" and ids == (1, 1) and m.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                    seen["service_heartbeat"] = m.type == mavlink.MAV_TYPE_OCTOROTOR
                elif kind == "HEARTBEAT":
                    seen["vehicle_heartbeat"] = True
                elif kind == "ATTITUDE":
                    vehicle_t = m.time_boot_ms / 1e3
                elif kind == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_INJECT_FAILURE:
                    seen["ack"] = (ids, m.result)
                elif kind == "STATUSTEXT" and ids == (1, 1) and "mixer {3}" in m.text:
                    seen["text"] = m.text
            if injected_at is None and vehicle_t >= 6.0:  # hovering: motor 3 off, from the GCS
                injected_at = vehicle_t
                gcs.sendto(ground.command_long_encode(1, 1, mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                                      mavlink.FAILURE_UNIT_SYSTEM_MOTOR,
                                                      mavlink.FAILURE_TYPE_OFF, 3, 0, 0, 0, 0).pack(ground),
                           daemon_addr)
                for junk in (b"", b"\x00" * 7, b"\xfd\x10garbage", b"hello", no_marker(os.urandom(40))):
                    gcs.sendto(junk, daemon_addr)
            if seen["text"] and seen["ack"]:
                break
        daemon.popen.send_signal(signal.SIGTERM)
        assert daemon.wait(20.0) == 0
    finally:
        stop_all(procs)
        gcs.close()
    assert seen["service_heartbeat"] and not seen["vehicle_heartbeat"]
    assert seen["ack"] == ((1, 1), mavlink.MAV_RESULT_ACCEPTED)
    assert seen["text"] == "FTC: motor 3 failed, mixer {3} active", (
        seen, injected_at, [(e["t_s"], e["kind"], e.get("motor")) for e in read_events(tmp_path / "events.jsonl")])
    truth = read_events(tmp_path / "truth.jsonl")
    fault = next(r for r in truth if r["kind"] == "fault_injected")
    assert (fault["motor"], fault["type"], fault["source"]) == (3, "off", "mavlink")
    assert fault["t_s"] == pytest.approx(injected_at, abs=0.5)
    events = read_events(tmp_path / "events.jsonl")
    iso = [e for e in events if e["kind"] == "fault_isolated"]
    assert [e["motor"] for e in iso] == [3]
    stopped = events[-1]
    assert stopped["kind"] == "stopped" and stopped["reason"] == "SIGTERM"
    assert stopped["gcs_to_vehicle"] >= 1 and stopped["gcs_malformed"] == 4  # b"" parses to nothing


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_garbage_is_counted_and_a_stop_signal_leaves_complete_logs(tmp_path, sig):
    """The daemon against a scripted vehicle socket: lockstep by hand, junk in between;
    SIGTERM and SIGINT (Ctrl-C) both stop it cleanly."""
    vehicle = _free_udp_socket()
    vehicle.settimeout(5.0)
    v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    stranger = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    parser = mavlink.MAVLink(None)
    daemon = spawn("ftc-run", ftc_argv("run", "--connect", f"udpout:127.0.0.1:{vehicle.getsockname()[1]}",
                                       "--log-dir", str(tmp_path)), tmp_path)
    periods, junk, foreign = 50, 0, 0
    try:
        data, addr = vehicle.recvfrom(65535)  # the daemon's first HEARTBEAT
        assert [m.get_type() for m in parser.parse_buffer(data)] == ["HEARTBEAT"]
        for k in range(periods):
            vehicle.sendto(v.attitude_encode(5 * k, 0, 0, 0, 0, 0, 0).pack(v), addr)
            if k % 10 == 3:
                vehicle.sendto(no_marker(os.urandom(30)), addr)
                vehicle.sendto(v.attitude_encode(5 * k, 0, 0, 0, 0, 0, 0).pack(v)[:-5], addr)
                junk += 2
                vehicle.sendto(stranger.attitude_encode(5 * k, 1, 1, 1, 0, 0, 0).pack(stranger), addr)
                foreign += 1
            while True:
                msgs = parser.parse_buffer(vehicle.recvfrom(65535)[0]) or []
                if any(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for m in msgs):
                    break
        daemon.popen.send_signal(sig)
        assert daemon.wait(20.0) == 0
    finally:
        stop_all([daemon])
        vehicle.close()
    name = signal.Signals(sig).name
    events = read_events(tmp_path / "events.jsonl")
    stopped = events[-1]
    assert stopped["kind"] == "stopped" and stopped["reason"] == name
    assert (stopped["periods"], stopped["vehicle_malformed"], stopped["vehicle_foreign"]) == (periods, junk, foreign)
    msgs = tlog_messages(tmp_path / "flight.tlog")
    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    assert len(att) == periods + foreign  # everything seen is logged, foreign packets too
    commands = [m for m in msgs if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
    assert len(commands) == periods + 1 and list(commands[-1].controls) == [0.0] * 8  # on the ground: motors off
    assert msgs[-1].get_type() == "STATUSTEXT" and msgs[-1].text == f"FTC: stopping ({name})"
    assert f"ftc run: stopped ({name})" in daemon.stderr()
    assert "Traceback" not in daemon.stderr()
    json.dumps(stopped)  # the counters are plain JSON


def test_sigkill_leaves_readable_logs_written_as_they_went(tmp_path):
    """No clean shutdown at all: what the daemon logged is already on disk, whole."""
    vehicle = _free_udp_socket()
    vehicle.settimeout(5.0)
    v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    env = {"FTC_FLIGHT__TAKEOFF_S": "0.1"}  # a mode change (an event) at 0.1 s
    daemon = spawn("ftc-run", ftc_argv("run", "--connect", f"udpout:127.0.0.1:{vehicle.getsockname()[1]}",
                                       "--log-dir", str(tmp_path)), tmp_path, env=env)
    periods = 40
    try:
        _, addr = vehicle.recvfrom(65535)  # the first HEARTBEAT
        for k in range(periods):
            vehicle.sendto(v.local_position_ned_encode(5 * k, 0, 0, 0, 0, 0, 0).pack(v)
                           + v.attitude_encode(5 * k, 0, 0, 0, 0, 0, 0).pack(v), addr)
            while not any(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
                          for m in parser.parse_buffer(vehicle.recvfrom(65535)[0]) or []):
                pass
        # while it still runs, another process already reads every period in the files
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            msgs = tlog_messages(tmp_path / "flight.tlog")
            if sum(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for m in msgs) == periods:
                break
            time.sleep(0.05)
        daemon.popen.kill()
        assert daemon.wait(20.0) == -signal.SIGKILL
    finally:
        stop_all([daemon])
        vehicle.close()
    msgs = tlog_messages(tmp_path / "flight.tlog")
    assert sum(m.get_type() == "ATTITUDE" for m in msgs) == periods
    assert sum(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for m in msgs) == periods
    assert "FTC: mode takeoff" in [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    size = (tmp_path / "flight.tlog").stat().st_size
    assert size == sum(8 + len(m.get_msgbuf()) for m in msgs)  # no torn record at the end
    lines = (tmp_path / "events.jsonl").read_text(encoding="utf-8").splitlines()
    events = [json.loads(line) for line in lines]  # every line whole
    # (a stall of this shared VM is reported as loop_overrun, which may come in between)
    events = [e for e in events if e["kind"] != "loop_overrun"]
    assert (events[0]["kind"], events[0]["reason"]) == ("fresh_start", "no journal")
    assert (events[1]["kind"], events[1]["mode"], events[1]["t_s"]) == ("mode_changed", "takeoff", 0.1)
    assert "stopped" not in [e["kind"] for e in events]
    assert "stopped" not in daemon.stderr()  # nothing was written at a shutdown
