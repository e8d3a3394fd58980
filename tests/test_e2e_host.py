"""The daemon on a busy host, as real processes on loopback against a realtime SITL.

- SIGSTOP/SIGCONT of the daemon (0.1 to 0.5 s) in a hover with rpm telemetry: no healthy
  motor isolated, the vehicle flies on, each pause reported as ``loop_overrun`` with its
  wall-clock length;
- ``kill -9`` of the daemon with motor 6 failed and isolated, and the same command started
  again at once: the new daemon resumes from ``state.json`` (failed [6], no second
  take-off), with and without rpm telemetry.

What happened to the vehicle is read from the SITL's truth logs (truth.jsonl, state.csv).
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from ftc_service.control.events import read_events
from ftc_service.harness.holdout_attacks import command_gaps_s
from ftc_service.harness.rig import ftc_argv, spawn, stop_all, wait_for_listen_port, write_toml
from ftc_service.offline.summary import read_state_csv

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]
TAKEOFF_S, ALTITUDE_M = 1.5, 1.0


def start_rig(run_dir: Path, *, esc_hz: float, faults=()):
    """A realtime SITL (its scenario's faults at their vehicle times) and the daemon on it."""
    write_toml(run_dir / "scenario.toml", {
        "name": "host-test", "duration_s": 600.0, "seed": 2,
        "flight": {"takeoff_s": TAKEOFF_S, "altitude_m": ALTITUDE_M, "land_s": 590.0},
        "faults": [{"t_s": t, "motor": m, "type": k} for t, m, k in faults],
        "sitl": {"esc_telemetry_hz": esc_hz}})
    sitl = spawn("ftc-sitl", ftc_argv("sitl", "--realtime", "--listen", "udpin:127.0.0.1:0", "--scenario",
                                      str(run_dir / "scenario.toml"), "--log-dir", str(run_dir)), run_dir)
    port = wait_for_listen_port(sitl)
    write_toml(run_dir / "daemon.toml", {
        "connect": f"udpout:127.0.0.1:{port}", "log_dir": str(run_dir),
        "flight": {"takeoff_s": TAKEOFF_S, "altitude_m": ALTITUDE_M, "land_s": 590.0}})
    return sitl, daemon_argv(run_dir)


def daemon_argv(run_dir: Path) -> list[str]:
    return ftc_argv("run", "--config", str(run_dir / "daemon.toml"))


def wait_for(path: Path, pred, timeout_s: float, procs) -> dict:
    """The first event of the daemon log ``path`` (or, a directory: of any daemon's log in
    it) for which ``pred`` holds."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        paths = [path] if path.suffix else sorted(path.glob("d*/events.jsonl"))
        for p in paths:
            if p.exists():
                for e in read_events(p):
                    if pred(e):
                        return e
        for p in procs:
            assert p.poll() is None, f"{p.name} exited with {p.poll()}:\n{p.stderr()[-3000:]}"
        time.sleep(0.02)
    raise AssertionError(f"no such event in {path} within {timeout_s} s")


def truth_of(run_dir: Path):
    truth = read_events(run_dir / "truth.jsonl")
    state = read_state_csv(run_dir / "state.csv")
    return truth, state


def test_sigstop_of_the_daemon_in_hover_isolates_nothing_and_is_reported(tmp_path):
    sitl, argv = start_rig(tmp_path, esc_hz=100.0)
    procs = [sitl]
    pauses = []
    try:
        daemon = spawn("ftc-run", argv, tmp_path)
        procs.append(daemon)
        hover = wait_for(tmp_path / "events.jsonl", lambda e: e.get("mode") == "hover", 60.0, procs)
        offset = time.monotonic() - hover["t_s"]  # realtime: vehicle time ~ wall time - offset
        for pause_s in (0.1, 0.2, 0.3, 0.5):
            time.sleep(1.5)
            t0 = time.monotonic()
            os.kill(daemon.popen.pid, signal.SIGSTOP)
            time.sleep(pause_s)
            os.kill(daemon.popen.pid, signal.SIGCONT)
            pauses.append((pause_s, t0 - offset, time.monotonic() - t0))
        time.sleep(2.0)
        daemon.popen.send_signal(signal.SIGTERM)
        assert daemon.wait(20.0) == 0, daemon.stderr()[-3000:]
    finally:
        stop_all(procs)
    events = read_events(tmp_path / "events.jsonl")
    assert [e for e in events if e["kind"] in ("fault_detected", "fault_isolated")] == []
    overruns = [e for e in events if e["kind"] == "loop_overrun"]
    for pause_s, t_v, actual_s in pauses:
        near = [e for e in overruns if t_v - 0.7 <= e["t_s"] <= t_v + actual_s + 0.5]  # pauses are 1.5 s apart
        assert near, (pause_s, t_v, overruns)
        stall = max(near, key=lambda e: e["stall_s"])
        assert actual_s - 0.02 <= stall["stall_s"] <= actual_s + 0.1, (pause_s, actual_s, stall)
        # the kernel queues only what the socket buffer holds of a paused half second of all the
        # streams (ATTITUDE at 200 Hz is part of them): 35-100 of the 100 periods were seen
        assert stall["cause"] == "daemon_paused" and stall["periods_queued"] >= round(0.25 * actual_s / 0.005)
    truth, state = truth_of(tmp_path)
    assert not [r for r in truth if r["kind"] == "crash"]
    window = (state["t_s"] > pauses[0][1] - 1.0) & (state["t_s"] < pauses[-1][1] + 2.0)
    altitude = -state["z_m"][window]
    assert np.abs(altitude - ALTITUDE_M).max() < 0.3, np.abs(altitude - ALTITUDE_M).max()


def test_kill_9_and_an_immediate_restart_resumes_the_failed_set(tmp_path):
    """With rpm, the harder case of a restart: the ESC channel judges the rotors from the
    first period on (without rpm the observer holds off; tests/test_e2e_standby.py
    resumes without rpm after a takeover)."""
    t_fault = 5.0
    sitl, argv = start_rig(tmp_path, esc_hz=100.0, faults=[(t_fault, 6, "off")])
    procs = [sitl]
    try:
        first = spawn("ftc-run", argv, tmp_path)
        procs.append(first)
        wait_for(tmp_path / "events.jsonl", lambda e: e["kind"] == "fault_isolated", 60.0, procs)
        time.sleep(1.2)  # hover on seven motors; the journal is refreshed meanwhile
        first.popen.kill()
        second = spawn("ftc-run-2", argv, tmp_path)  # at once, the same command
        t_kill = time.monotonic()
        procs.append(second)
        assert first.wait(10.0) == -signal.SIGKILL
        resumed = wait_for(tmp_path / "events.jsonl", lambda e: e["kind"] in ("resumed", "fresh_start")
                           and e["t_s"] > t_fault, 30.0, procs[::2])
        time.sleep(max(0.0, 3.0 - (time.monotonic() - t_kill)))
        second.popen.send_signal(signal.SIGTERM)
        assert second.wait(20.0) == 0, second.stderr()[-3000:]
    finally:
        stop_all(procs)
    truth, state = truth_of(tmp_path)
    gaps = command_gaps_s(tmp_path / "flight.tlog")
    assert not [r for r in truth if r["kind"] == "crash"], (gaps, truth)
    # a restart slower than the SITL's 0.5 s ESC failsafe (a slow hour of a shared host: the
    # start-up is CPU-bound) lets the vehicle cut its motors for a moment; the rotors'
    # spin-up after it is no evidence of a fault (FlightCore.rebaseline), and the vehicle
    # climbs back. The speed of the restart itself is `ftc bench restart`'s figure.
    cut = any(r["kind"] == "esc_failsafe" for r in truth)
    assert resumed["kind"] == "resumed" and resumed["failed"] == [6], resumed
    events = read_events(tmp_path / "events.jsonl")
    iso = [(e["motor"], e["t_s"]) for e in events if e["kind"] == "fault_isolated"]
    assert [m for m, _ in iso] == [6] and iso[0][1] < resumed["t_s"]  # isolated once, before the kill
    after = [e for e in events if e["t_s"] >= resumed["t_s"]]
    assert not [e for e in after if e["kind"] == "mode_changed" and e["mode"] == "takeoff"]
    # up to the second daemon's stop (SIGTERM): after it the SITL's ESC failsafe cuts the
    # motors by design, and under load the SITL may log that before it is stopped
    stopped = [e for e in after if e["kind"] == "stopped"]
    assert stopped, [e["kind"] for e in after]
    window = (state["t_s"] > resumed["t_s"] - 1.5) & (state["t_s"] <= stopped[-1]["t_s"])
    assert window.sum() > 100, window.sum()
    altitude = -state["z_m"][window]
    err = np.abs(altitude - ALTITUDE_M)
    if not cut:
        assert err.max() < 0.3, (err.max(), gaps)
    else:  # back at the hover altitude for the last half second before the stop
        settled = state["t_s"][window] > stopped[-1]["t_s"] - 0.5
        assert err.max() < 0.8 and err[settled].max() < 0.3, (err.max(), err[settled].max(), gaps)


def restart_trials(run_dir: Path, tries: int, esc_hz: float = 100.0, every_s: float = 1.5,
                   delay_s: float = 0.0) -> dict:
    """Hover with motor 6 failed, then ``tries`` times: kill -9 of the daemon and the same
    command again at once (or ``delay_s`` later). The figures from the SITL's truth and the
    flight log."""
    run_dir.mkdir(parents=True, exist_ok=True)
    sitl, argv = start_rig(run_dir, esc_hz=esc_hz, faults=[(5.0, 6, "off")])
    procs = [sitl]
    try:
        daemon = spawn("ftc-run-0", argv, run_dir)
        procs.append(daemon)
        wait_for(run_dir / "events.jsonl", lambda e: e["kind"] == "fault_isolated", 60.0, procs)
        for k in range(1, tries + 1):
            time.sleep(every_s)
            daemon.popen.kill()
            time.sleep(delay_s)
            daemon = spawn(f"ftc-run-{k}", argv, run_dir)
            procs.append(daemon)
        time.sleep(every_s + 1.0)
    finally:
        stop_all(procs)
    events = read_events(run_dir / "events.jsonl")
    truth, state = truth_of(run_dir)
    crash = next((r for r in truth if r["kind"] == "crash"), None)
    resumed = [e for e in events if e["kind"] == "resumed"]
    gaps = command_gaps_s(run_dir / "flight.tlog")
    after = state["t_s"] > 5.0
    return {
        "tries": tries, "esc_telemetry_hz": esc_hz, "crashed": crash is not None,
        "survived_tries": tries if crash is None else sum(e["t_s"] < crash["t_s"] for e in resumed),
        "resumed": len(resumed), "resumed_failed": sorted({tuple(e["failed"]) for e in resumed}),
        "fresh_starts_after_first": [e["reason"] for e in events if e["kind"] == "fresh_start"][1:],
        "isolations": [(e["motor"], e["t_s"]) for e in events if e["kind"] == "fault_isolated"],
        "esc_failsafes": sum(r["kind"] == "esc_failsafe" for r in truth),
        "max_altitude_error_m": round(float(np.abs(-state["z_m"][after] - ALTITUDE_M).max()), 3),
        "command_gap_median_s": float(np.median([g for g, _ in gaps])) if gaps else None,
        "command_gap_max_s": max((g for g, _ in gaps), default=None),
    }


if __name__ == "__main__":  # python tests/test_e2e_host.py [TRIES [ESC_HZ [DELAY_S]]]: kill -9 + restart survival
    import json
    import sys
    import tempfile

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    hz = float(sys.argv[2]) if len(sys.argv) > 2 else 100.0
    delay = float(sys.argv[3]) if len(sys.argv) > 3 else 0.0
    with tempfile.TemporaryDirectory(prefix="ftc-restarts-") as tmp:
        print(json.dumps(restart_trials(Path(tmp), n, hz, delay_s=delay), indent=1))
