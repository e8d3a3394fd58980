"""``ftc bench restart``: exec of ``ftc run`` to its first motor command, against a SITL.

A daemon killed in flight (``kill -9``, restarted at once by systemd) must command the
vehicle again before the SITL's motor failsafe (0.5 s without a command) cuts the
motors. This measures that gap as a user sees it:

1. ``ftc sitl --realtime`` on a free port, streaming at ``--rate-hz``;
2. a UDP relay between daemon and SITL (in this process) that stamps, with
   ``time.perf_counter``, the first datagram of each daemon (its start-up HEARTBEAT)
   and its first SET_ACTUATOR_CONTROL_TARGET; the relay keeps the SITL streaming
   between runs, as it does for a daemon restarted in flight;
3. ``--runs`` times: exec ``ftc run`` (this interpreter), wait for its first command,
   ``kill -9`` it, and start the next one at once.

The daemons run with Python's bytecode cache on (``PYTHONDONTWRITEBYTECODE`` removed
from their environment), as an installed package has it, after one unmeasured start
that fills the cache.

With ``--rt-priority N`` each daemon is exec'd under ``chrt -f N`` (SCHED_FIFO from its
first instruction, as the systemd unit starts it: ``CPUSchedulingPolicy=fifo``), so its
start-up does not wait for a CPU behind ordinary processes; the SITL and the relay stay
at normal priority.

With ``--baseline DIR`` every run is paired with one of the daemon found on
``PYTHONPATH=DIR`` (another checkout, e.g. ``git archive OLD | tar -x -C DIR``),
alternating, so both are measured side by side under the same load.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["Relay", "bench_restart", "register"]

_MSG_ID_ACTUATOR_CONTROL_TARGET = 139


class Relay:
    """Forwards datagrams between one daemon (front port) and the SITL; stamps arrivals.

    Parameters
    ----------
    sitl_port
        The SITL's ``udpin`` port on 127.0.0.1.
    """

    def __init__(self, sitl_port: int) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.back.connect(("127.0.0.1", sitl_port))
        self.port = self.front.getsockname()[1]
        self._daemon: tuple[str, int] | None = None
        self._retired: set[tuple[str, int]] = set()  # killed daemons: their queued datagrams
        self._lock = threading.Lock()
        self.first_packet_s: float | None = None
        self.first_command_s: float | None = None
        self.command_seen = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="relay", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def arm(self) -> None:
        """Forget the last daemon: the next datagrams are a new daemon's first."""
        with self._lock:
            if self._daemon is not None:
                self._retired.add(self._daemon)
            self._daemon = None
            self.first_packet_s = self.first_command_s = None
            self.command_seen.clear()

    def _keepalive(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        from ftc_link.framing import Packer

        packer = Packer(255, 190)  # a new one each time: every keepalive is sequence 0
        self.back.send(packer.pack(packer.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                               0, 0, 0)))

    def _run(self) -> None:
        from ftc_link.wire import msg_id  # (pymavlink: not imported while the CLI starts)

        next_keepalive = 0.0
        while not self._stop.is_set():
            now = time.perf_counter()
            if now >= next_keepalive:  # the SITL streams to peers heard from recently
                self._keepalive()
                next_keepalive = now + 1.0
            ready, _, _ = select.select([self.front, self.back], [], [], 0.05)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65536)
                except OSError:  # e.g. the port of a killed daemon refused a datagram
                    continue
                t = time.perf_counter()
                if sock is self.front:
                    with self._lock:
                        if addr in self._retired:
                            continue
                        if self._daemon is None:
                            self._daemon = addr
                            self.first_packet_s = t
                        if (addr == self._daemon and self.first_command_s is None
                                and msg_id(data) == _MSG_ID_ACTUATOR_CONTROL_TARGET):
                            self.first_command_s = t
                            self.command_seen.set()
                    try:
                        self.back.send(data)
                    except OSError:
                        pass
                else:
                    target = self._daemon
                    if target is not None:
                        try:
                            self.front.sendto(data, target)
                        except OSError:
                            pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.front.close()
        self.back.close()


def _one_run(relay: Relay, argv: list[str], env: dict[str, str], run_dir: Path,
             timeout_s: float) -> dict[str, Any]:
    run_dir.mkdir(parents=True, exist_ok=True)
    relay.arm()
    with (run_dir / "ftc-run.err").open("wb") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err, stdin=subprocess.DEVNULL,
                                env=env, cwd=run_dir)
        try:
            seen = relay.command_seen.wait(timeout_s)
        finally:
            proc.kill()  # kill -9, as a crash would
            _, status, usage = os.wait4(proc.pid, 0)
            proc.returncode = os.waitstatus_to_exitcode(status)
    first_command_s = relay.first_command_s if seen else None
    return {"first_command_s": round(first_command_s - t0, 4) if first_command_s is not None else None,
            "first_packet_s": (round(relay.first_packet_s - t0, 4)
                               if relay.first_packet_s is not None else None),
            # CPU the daemon used until it was killed, just after its first command: its
            # start-up work, whatever else the shared machine was doing meanwhile
            "cpu_s": round(usage.ru_utime + usage.ru_stime, 4)}


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    cmd = [r["first_command_s"] for r in runs if r["first_command_s"] is not None]
    pkt = [r["first_packet_s"] for r in runs if r["first_packet_s"] is not None]
    cpu = [r["cpu_s"] for r in runs if r["first_command_s"] is not None]
    return {
        "exec_to_first_command_median_s": round(statistics.median(cmd), 4) if cmd else None,
        "exec_to_first_command_min_s": min(cmd, default=None),
        "exec_to_first_command_max_s": max(cmd, default=None),
        "exec_to_first_packet_median_s": round(statistics.median(pkt), 4) if pkt else None,
        "cpu_to_first_command_median_s": round(statistics.median(cpu), 4) if cpu else None,
        "no_command": len(runs) - len(cmd),
        "runs": runs,
    }


def bench_restart(out_dir: Path, runs: int = 10, rate_hz: float = 500.0,
                  baseline: Path | None = None, timeout_s: float = 10.0,
                  rt_priority: int | None = None) -> dict[str, Any]:
    """Run the benchmark of the module docstring; its JSON document."""
    from ftc_service.harness.rig import ftc_argv, spawn, stop_all, wait_for_listen_port, write_toml

    out_dir.mkdir(parents=True, exist_ok=True)
    period = 1.0 / rate_hz
    write_toml(out_dir / "daemon.toml", {"core": {"control_period_s": period},
                                         "flight": {"takeoff_s": 3600.0, "land_s": 7200.0}})
    sitl = spawn("ftc-sitl", ftc_argv("sitl", "--realtime", "--listen", "udpin:127.0.0.1:0",
                                      "--control-period", f"{period:g}", "--log-dir", str(out_dir)),
                 out_dir)
    relay = None
    current: list[dict[str, Any]] = []
    base: list[dict[str, Any]] = []
    try:
        relay = Relay(wait_for_listen_port(sitl))
        relay.start()
        argv = ftc_argv("run", "--connect", f"udpout:127.0.0.1:{relay.port}",
                        "--config", str(out_dir / "daemon.toml"), "--log-dir", "logs")
        if rt_priority is not None:
            argv = ["chrt", "-f", str(rt_priority), *argv]
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONDONTWRITEBYTECODE")}
        # the daemon of this checkout (the one running the bench), not whatever an
        # editable install points at
        env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2])
        base_env = {**env, "PYTHONPATH": str(baseline)} if baseline is not None else None
        for variant in (env, base_env):  # fill the bytecode caches
            if variant is not None:
                _one_run(relay, argv, variant, out_dir / "warm-up", timeout_s)
        for i in range(runs):
            print(f"ftc bench restart: run {i + 1} of {runs}", file=sys.stderr, flush=True)
            current.append(_one_run(relay, argv, env, out_dir / f"run-{i:02d}", timeout_s))
            if base_env is not None:
                base.append(_one_run(relay, argv, base_env, out_dir / f"baseline-{i:02d}", timeout_s))
    finally:
        if relay is not None:
            relay.close()
        stop_all([sitl])
    doc: dict[str, Any] = {"rate_hz": rate_hz, "runs": runs, "rt_priority": rt_priority,
                           "current": _summary(current)}
    if baseline is not None:
        doc["baseline"] = {"pythonpath": str(baseline), **_summary(base)}
        a = doc["current"]["exec_to_first_command_median_s"]
        b = doc["baseline"]["exec_to_first_command_median_s"]
        doc["median_ratio_current_to_baseline"] = round(a / b, 3) if a and b else None
        a = doc["current"]["cpu_to_first_command_median_s"]
        b = doc["baseline"]["cpu_to_first_command_median_s"]
        doc["cpu_ratio_current_to_baseline"] = round(a / b, 3) if a and b else None
    return doc


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = subparsers.add_parser(
        "restart", help="exec of ftc run to its first motor command against a realtime SITL",
        description="Start a realtime SITL, then exec `ftc run` --runs times (each killed with "
        "SIGKILL once it has sent its first motor command, the next started at once) and time "
        "exec to first command through a relay. JSON on stdout.")
    p.add_argument("--runs", type=int, default=10, metavar="N", help="daemon starts (default 10)")
    p.add_argument("--rate-hz", type=float, default=500.0, metavar="HZ",
                   help="SITL telemetry and control rate (default 500)")
    p.add_argument("--baseline", type=Path, default=None, metavar="DIR",
                   help="also time the daemon of another checkout (PYTHONPATH=DIR), alternating")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="exec each daemon under `chrt -f N` (SCHED_FIFO, as the systemd unit "
                   "starts it; default: normal scheduling)")
    p.add_argument("--out", type=Path, default=Path("ftc-bench-restart"), metavar="DIR",
                   help="run directory (default ftc-bench-restart)")
    p.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    if args.runs < 1 or not args.rate_hz > 0:
        print("ftc bench restart: --runs must be >= 1 and --rate-hz > 0", file=sys.stderr)
        return 2
    if args.rt_priority is not None and not 1 <= args.rt_priority <= 99:
        print("ftc bench restart: --rt-priority must be 1-99", file=sys.stderr)
        return 2
    if args.baseline is not None and not args.baseline.is_dir():
        print(f"ftc bench restart: --baseline {args.baseline} is not a directory", file=sys.stderr)
        return 2
    doc = bench_restart(args.out.resolve(), args.runs, args.rate_hz,
                        args.baseline.resolve() if args.baseline else None, rt_priority=args.rt_priority)
    print(json.dumps(doc, indent=1))
    return 0 if doc["current"]["no_command"] == 0 else 1
