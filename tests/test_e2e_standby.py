"""The hot standby against a realtime SITL, as real processes on loopback
(docs/daemon.md, "Hot standby and fencing").

- ``kill -9`` of the commanding daemon with a CPU hog per core, motor 6 failed, observer
  only (no rpm telemetry): the standby takes over before the SITL's 0.5 s ESC failsafe,
  with the failed set; a new standby is started at once in the killed one's place (as
  systemd does). A few tries here; ``python tests/test_e2e_standby.py 20`` runs more.
- A paused (SIGSTOP) active that wakes after the standby took over: refused, says so.
- A ``udpin`` vehicle link: a standby on its active's port exits 2 and says why; each on
  a port of its own, the vehicle sending to both (two outputs in front of the SITL), the
  standby takes over after a kill -9.

What happened to the vehicle is read from the SITL's truth logs (truth.jsonl, state.csv).
"""

from __future__ import annotations

import os
import select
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
from pymavlink.dialects.v20 import common as mavlink

from ftc_service.control.events import read_events
from ftc_service.harness.rig import ftc_argv, spawn, stop_all, wait_for_listen_port, write_toml
from ftc_service.offline.summary import read_state_csv
from test_e2e_host import wait_for as wait_events

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]
TAKEOFF_S, ALTITUDE_M, T_FAULT = 1.5, 1.0, 5.0


def start_rig(run_dir: Path, esc_hz: float = 0.0):
    write_toml(run_dir / "scenario.toml", {
        "name": "standby-test", "duration_s": 600.0, "seed": 2,
        "flight": {"takeoff_s": TAKEOFF_S, "altitude_m": ALTITUDE_M, "land_s": 590.0},
        "faults": [{"t_s": T_FAULT, "motor": 6, "type": "off"}],
        "sitl": {"esc_telemetry_hz": esc_hz}})
    # the SITL and the daemons at SCHED_FIFO 10, as the systemd units run the daemons and
    # the hold-out ran its SITL (the CPU hogs run under the normal scheduler)
    sitl = spawn("ftc-sitl", ["chrt", "-f", "10"] + ftc_argv("sitl", "--realtime", "--listen", "udpin:127.0.0.1:0", "--scenario",
                                      str(run_dir / "scenario.toml"), "--log-dir", str(run_dir)), run_dir)
    port = wait_for_listen_port(sitl)
    write_toml(run_dir / "daemon.toml", {
        "connect": f"udpout:127.0.0.1:{port}", "state_dir": str(run_dir / "state"),
        "core": {"use_esc": esc_hz > 0}, "rt_priority": 10,
        "flight": {"takeoff_s": TAKEOFF_S, "altitude_m": ALTITUDE_M, "land_s": 590.0}})
    return sitl


def daemon(run_dir: Path, name: str, standby: bool):
    argv = ftc_argv("run", "--config", str(run_dir / "daemon.toml"), "--log-dir", str(run_dir / name),
                    "--standby" if standby else "--fencing")
    return spawn(name, argv, run_dir)


def holder_pid(run_dir: Path) -> tuple[int, int]:
    """(term, pid) of the seat file."""
    term, pid, _ = struct.unpack_from("<QQQ", (run_dir / "state" / "seat").read_bytes())
    return term, pid


def wait_ready(proc, timeout_s: float = 30.0) -> None:
    """Until the daemon has opened its links (its ``ftc run: vehicle ...`` line)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if "ftc run: vehicle" in proc.stderr():
            return
        assert proc.poll() is None, proc.stderr()[-3000:]
        time.sleep(0.02)
    raise AssertionError(f"{proc.name} not ready within {timeout_s} s")


def hogs(n: int) -> list[subprocess.Popen]:
    """One busy process per core."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def standby_trials(run_dir: Path, tries: int, every_s: float = 2.0, hog: bool = True) -> dict:
    """Hover with motor 6 failed, an active and a standby; ``tries`` times kill -9 the
    commanding daemon (a busy process per core meanwhile) and start a new standby in its
    place at once. The figures from the SITL's truth and the daemons' events."""
    run_dir.mkdir(parents=True, exist_ok=True)
    sitl = start_rig(run_dir)
    procs = [sitl]
    busy: list[subprocess.Popen] = []
    names = {}
    try:
        for k, standby in ((0, False), (1, True)):
            p = daemon(run_dir, f"d{k}", standby)
            procs.append(p)
            names[p.popen.pid] = f"d{k}"
        wait_events(run_dir, lambda e: e["kind"] == "fault_isolated", 90.0, procs)
        time.sleep(1.5)  # the journal has the failed set
        busy = hogs(os.cpu_count() or 1) if hog else []
        kills = []
        for k in range(2, tries + 2):
            time.sleep(every_s)
            term, pid = holder_pid(run_dir)
            victim = next(p for p in procs if p.popen.pid == pid)
            victim.popen.kill()
            kills.append((term, names[pid], time.monotonic()))
            p = daemon(run_dir, f"d{k}", True)
            procs.append(p)
            names[p.popen.pid] = f"d{k}"
            wait_ready(p)  # (systemd: the unit is active once READY=1)
        time.sleep(every_s + 1.0)
    finally:
        for h in busy:
            h.kill()
        stop_all(procs)
    truth = read_events(run_dir / "truth.jsonl")
    state = read_state_csv(run_dir / "state.csv")
    took = [e for k in range(tries + 2) if (run_dir / f"d{k}" / "events.jsonl").exists()
            for e in read_events(run_dir / f"d{k}" / "events.jsonl") if e["kind"] in ("took_over", "resumed")]
    crash = next((r for r in truth if r["kind"] == "crash"), None)
    after = state["t_s"] > T_FAULT + 1.5
    return {
        "tries": tries, "hog_per_core": hog, "crashed": crash is not None,
        "esc_failsafes": sum(r["kind"] == "esc_failsafe" for r in truth),
        "seat_takeovers": sum(r["kind"] == "seat_taken" for r in truth),
        "took_over": [(e["term"], e["silent_s"]) for e in took if e["kind"] == "took_over"],
        "resumed_failed": sorted({tuple(e["failed"]) for e in took if e["kind"] == "resumed"}),
        "max_altitude_error_m": round(float(np.abs(-state["z_m"][after] - ALTITUDE_M).max()), 3),
        "min_altitude_m": round(float((-state["z_m"][after]).min()), 3),
        "fenced_refusals": sum(r["kind"] == "seat_fenced" for r in truth),
    }


def test_kill_9_of_the_active_under_a_cpu_hog_per_core_the_standby_flies_on(tmp_path):
    r = standby_trials(tmp_path, 3)
    assert not r["crashed"] and r["esc_failsafes"] == 0, r
    assert r["seat_takeovers"] >= 4 and len(r["took_over"]) >= 4, r  # d0 at start, then one per kill
    assert r["resumed_failed"] == [(6,)], r
    assert r["max_altitude_error_m"] < 0.3, r


def test_a_paused_active_that_wakes_after_the_takeover_is_fenced_and_says_so(tmp_path):
    sitl = start_rig(tmp_path)
    procs = [sitl]
    try:
        procs += [daemon(tmp_path, "d0", False), daemon(tmp_path, "d1", True)]
        wait_events(tmp_path, lambda e: e["kind"] == "fault_isolated", 90.0, procs)
        time.sleep(1.5)
        term, pid = holder_pid(tmp_path)
        paused = next(p for p in procs if p.popen.pid == pid)
        other = next(p for p in procs[1:] if p is not paused)
        os.kill(pid, signal.SIGSTOP)
        took = wait_events(tmp_path / other.name / "events.jsonl",
                           lambda e: e["kind"] == "took_over" and e["term"] > term, 10.0, procs[:1])
        time.sleep(0.5)
        os.kill(pid, signal.SIGCONT)
        fenced = wait_events(tmp_path / paused.name / "events.jsonl",
                             lambda e: e["kind"] == "fenced" and e["term"] == term, 10.0, procs)
        time.sleep(2.0)
    finally:
        stop_all(procs)
    # by the seat file at its first period, or by the vehicle's refusal of its 1 Hz claim
    assert fenced["seat_term"] == took["term"] > term and fenced["by"] in ("seat file", "vehicle")
    truth = read_events(tmp_path / "truth.jsonl")
    seats = [r["term"] for r in truth if r["kind"] == "seat_taken"]
    assert seats[seats.index(took["term"]) - 1] == term  # the seat went from the paused term to the new one
    assert not [r for r in truth if r["kind"] in ("crash", "esc_failsafe")]
    assert [r for r in truth if r["kind"] == "seat_taken" and r["term"] == term] == \
        [r for r in truth if r["kind"] == "seat_taken" and r["term"] == term][:1]  # never handed back


def test_a_standby_on_the_active_s_udpin_port_exits_2_and_says_how_to_deploy_it(tmp_path):
    """A standby cannot bind the port its active holds on a ``udpin`` vehicle link (the
    vehicle sends to one address; docs/daemon.md, "Hot standby and fencing"): ``ftc run``
    exits 2 at once, naming the port and the deployments that work."""
    active = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the active's vehicle port
    active.bind(("127.0.0.1", 0))
    port = active.getsockname()[1]
    try:
        out = subprocess.run(ftc_argv("run", "--connect", f"udpin:127.0.0.1:{port}", "--standby",
                                      "--state-dir", str(tmp_path / "state"), "--log-dir", str(tmp_path / "logs")),
                             capture_output=True, text=True, timeout=60, cwd=tmp_path)
    finally:
        active.close()
    assert out.returncode == 2, out.stderr
    assert f"cannot open udpin:127.0.0.1:{port}: Address already in use" in out.stderr
    assert "cannot share one udpin port" in out.stderr


class VehicleOutput:
    """One MAVLink output of a vehicle that sends to a listening (``udpin``) daemon, as an
    autopilot's second serial or UDP output does: it hears the SITL (as one of its
    ``udpin`` peers, a HEARTBEAT a second keeps it streaming) and sends all of it to
    ``daemon_port``; what the daemon sends back goes to the SITL. One per daemon, each from
    its own address, so the SITL's seat fencing tells the daemons apart."""

    def __init__(self, sitl_port: int, daemon_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sitl, self.daemon = ("127.0.0.1", sitl_port), ("127.0.0.1", daemon_port)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vehicle-output", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        next_heartbeat = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_heartbeat:
                self.sock.sendto(gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                      0, 0, 0).pack(gcs), self.sitl)
                next_heartbeat = time.monotonic() + 1.0
            if not select.select([self.sock], [], [], 0.05)[0]:
                continue
            try:
                data, addr = self.sock.recvfrom(65536)
                self.sock.sendto(data, self.daemon if addr == self.sitl else self.sitl)
            except OSError:  # (a daemon not listening yet, or killed)
                pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_on_udpin_each_daemon_on_its_own_port_and_the_vehicle_sending_to_both_the_standby_takes_over(tmp_path):
    """Deployment (2) of docs/daemon.md, "Hot standby and fencing": the active and the
    standby each listen on a port of their own (``--connect udpin:``), the vehicle sends to
    both (here two outputs in front of the SITL). kill -9 of the commanding one, motor 6
    failed: the other takes over with the failed set, the vehicle flies on."""
    sitl = start_rig(tmp_path)
    sitl_port = wait_for_listen_port(sitl)
    ports = [_free_udp_port(), _free_udp_port()]
    outputs = [VehicleOutput(sitl_port, q) for q in ports]
    procs = [sitl]
    try:
        for k, q in enumerate(ports):
            argv = ftc_argv("run", "--config", str(tmp_path / "daemon.toml"), "--log-dir", str(tmp_path / f"d{k}"),
                            "--connect", f"udpin:127.0.0.1:{q}", "--standby" if k else "--fencing")
            procs.append(spawn(f"d{k}", argv, tmp_path))
        wait_events(tmp_path, lambda e: e["kind"] == "fault_isolated", 90.0, procs)
        time.sleep(1.5)  # the journal has the failed set
        term, pid = holder_pid(tmp_path)
        victim = next(p for p in procs if p.popen.pid == pid)
        other = next(p for p in procs[1:] if p is not victim)
        victim.popen.kill()
        took = wait_events(tmp_path / other.name / "events.jsonl",
                           lambda e: e["kind"] == "took_over" and e["term"] > term, 10.0, procs[:1])
        time.sleep(2.0)
    finally:
        stop_all(procs)
        for o in outputs:
            o.close()
    resumed = [e for e in read_events(tmp_path / other.name / "events.jsonl") if e["kind"] == "resumed"]
    assert resumed and resumed[-1]["failed"] == [6], resumed
    truth = read_events(tmp_path / "truth.jsonl")
    assert [r["term"] for r in truth if r["kind"] == "seat_taken"][-1] == took["term"]
    assert not [r for r in truth if r["kind"] in ("crash", "esc_failsafe")]
    state = read_state_csv(tmp_path / "state.csv")
    after = state["t_s"] > T_FAULT + 1.5
    assert float(np.abs(-state["z_m"][after] - ALTITUDE_M).max()) < 0.3


if __name__ == "__main__":  # python tests/test_e2e_standby.py [TRIES]: the figures of docs/daemon.md
    import json
    import tempfile

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    with tempfile.TemporaryDirectory(prefix="ftc-standby-") as tmp:
        print(json.dumps(standby_trials(Path(tmp), n), indent=1))

