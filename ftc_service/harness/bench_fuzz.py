"""``ftc bench fuzz``: seeded random and mutated datagrams at the daemon's vehicle port,
its GCS port and the SITL's port while the daemon hovers a realtime SITL at 1 m; the
verdict of each run and its counters against an offline replay.

Two rigs, because a ``udpout`` socket is connected (it takes datagrams from its peer's
address only):

- rig "daemon" (targets ``vehicle``, ``gcs``): ``ftc run --connect udpin:127.0.0.1:P
  --gcs udpin:127.0.0.1:Q`` and ``ftc sitl --listen udpout:127.0.0.1:P``, so the
  daemon's vehicle and GCS ports take datagrams from anyone; a genuine ground station
  (this process) sends a HEARTBEAT per second to Q;
- rig "sitl" (target ``sitl``): ``ftc sitl --listen udpin:127.0.0.1:0`` and ``ftc run
  --connect udpout:`` to it, as usual.

Both run ``--no-inject`` (an injected fault is a real one, not a false isolation).
Signed runs give every link a key (vehicle link, GCS link). The fuzz starts at 6 s of
vehicle time (the vehicle climbed to 1 m from 2.5 s) and runs at ``--rate`` per target
port, each port from its own socket (:func:`sitl.bench.send_at_rate`).

The verdict: both processes alive when the fuzz ended and exited 0 with no traceback, no
``fault_isolated`` in events.jsonl, no crash or ESC failsafe in truth.jsonl, true
altitude error (state.csv) at most 0.2 m from 1 s before the fuzz to its end, and every
predicted counter equal to the replay's after the genuine traffic is subtracted (what
the peer process sent, or the genuine ground station's heartbeats); with datagrams
dropped before parsing (``kernel_dropped``, SO_RXQ_OVFL, and the SITL's
``flood_dropped``) or telemetry parsed but never handled (the daemon's
``backlog_dropped`` after a stall) the counters may fall short of the replay by at most
what those can carry, and the comparison says so.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["FuzzOptions", "altitude_error_m", "compare_counters", "register", "rig_env", "run_cli", "run_fuzz",
           "run_rig"]

TAKEOFF_S, FUZZ_AT_S = 2.5, 6.0
MAX_ALTITUDE_ERROR_M = 0.2


@dataclass(frozen=True)
class FuzzOptions:
    """One ``ftc bench fuzz`` invocation."""

    count: int = 100_000       # random datagrams per target (and as many mutated)
    mutated: int | None = None  # mutated per target (default: ``count``)
    rate: float = 4000.0       # datagrams/s per target port
    seed: int = 1
    signed: tuple[bool, ...] = (False, True)
    targets: tuple[str, ...] = ("vehicle", "gcs", "sitl")
    esc: bool = True           # rpm telemetry on (ESC_STATUS at 100 Hz, the core uses it)

    @property
    def n_mutated(self) -> int:
        return self.count if self.mutated is None else self.mutated

    @property
    def fuzz_s(self) -> float:
        return (self.count + self.n_mutated) / self.rate


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rt_priority(pid: int) -> None:
    try:  # SCHED_FIFO where permitted (as the daemon's rt_priority)
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(10))
    except (AttributeError, PermissionError, OSError):
        pass


def _wait_line(proc, text: str, timeout_s: float = 60.0) -> None:
    from ftc_service.harness.rig import RigError

    deadline = time.monotonic() + timeout_s
    while text not in proc.stderr():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RigError(f"{proc.name} did not start:\n{proc.stderr()[-2000:]}")
        time.sleep(0.02)


def altitude_error_m(state_csv: Path, t_from: float, t_to: float) -> float | None:
    """Largest |true altitude - 1 m| from state.csv between two vehicle times (None: no rows)."""
    with state_csv.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None
    z0 = float(rows[0]["z_m"])
    window = [abs((z0 - float(r["z_m"])) - 1.0) for r in rows if t_from <= float(r["t_s"]) <= t_to]
    return round(max(window), 4) if window else None


def compare_counters(expected: dict[str, int], observed: dict[str, int], dropped: int,
                     max_per_datagram: int) -> dict[str, Any]:
    """Counter by counter: expected (replay), observed (live, genuine traffic subtracted),
    equal. ``ok``: all equal; or, with ``dropped`` > 0 (datagrams never parsed, or
    messages parsed but never handled), each observed at most the expected and the total
    shortfall within what that many datagrams moved in the replay."""
    rows = {k: {"expected": expected[k], "observed": observed[k], "equal": expected[k] == observed[k]}
            for k in expected}
    short = [expected[k] - observed[k] for k in expected]
    if dropped == 0:
        ok = all(d == 0 for d in short)
    else:
        ok = all(d >= 0 for d in short) and sum(short) <= dropped * max_per_datagram
    return {"ok": ok, "dropped_unhandled": dropped, "counters": rows}


class _GenuineGcs(threading.Thread):
    """A ground station: one HEARTBEAT (255/190) per second to the daemon's GCS port."""

    def __init__(self, port: int, key: bytes | None) -> None:
        super().__init__(daemon=True)
        from pymavlink.dialects.v20 import common as mav

        from ftc_link.signing import Signer

        self.sent = 0
        self.stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.connect(("127.0.0.1", port))
        self._link = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self._signer = Signer(key) if key is not None else None
        self._mav = mav

    def run(self) -> None:
        from ftc_link.framing import pack_next

        mav, link = self._mav, self._link
        while not self.stop.is_set():
            packet = pack_next(link, link.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            try:
                self._sock.send(self._signer.sign(packet) if self._signer else packet)
                self.sent += 1
            except OSError:
                pass
            self.stop.wait(1.0)
        self._sock.close()


def rig_env(stop_s: float, esc: bool) -> dict[str, str]:
    """The daemon's environment in these rigs: take-off at TAKEOFF_S to 1 m, no landing before ``stop_s``."""
    return {"FTC_FLIGHT__TAKEOFF_S": str(TAKEOFF_S), "FTC_FLIGHT__ALTITUDE_M": "1.0",
            "FTC_FLIGHT__LAND_S": str(stop_s + 100.0), "FTC_RT_PRIORITY": "10",
            "FTC_CORE__USE_ESC": "true" if esc else "false"}


def _start_rig(kind: str, run_dir: Path, key_file: Path | None, stop_s: float, esc: bool,
               sitl_extra: tuple[str, ...] = (), daemon_env: dict[str, str] | None = None):
    """Start the SITL and the daemon of one rig; (sitl, daemon, ports by target, t0).

    ``sitl_extra``: more ``ftc sitl`` arguments (``ftc bench holdout`` gives a scenario
    with its motor failures); ``daemon_env``: more of the daemon's settings."""
    from ftc_service.harness.rig import ftc_argv, spawn, wait_for_listen_port

    signed = ["--signing-key-file", str(key_file)] if key_file else []
    env = {**rig_env(stop_s, esc), **(daemon_env or {})}
    sitl_args = ["sitl", "--realtime", "--no-inject", "--log-dir", str(run_dir), "--json",
                 *sitl_extra, "--esc-telemetry-hz", "100" if esc else "0", *signed]
    if kind == "daemon":  # the daemon listens, the vehicle sends to it
        p, q = _free_port(), _free_port()
        gcs_signed = ["--gcs-signing-key-file", str(key_file)] if key_file else []
        daemon = spawn("ftc-run", ftc_argv("run", "--connect", f"udpin:127.0.0.1:{p}", "--gcs",
                                           f"udpin:127.0.0.1:{q}", "--log-dir", str(run_dir),
                                           *signed, *gcs_signed), run_dir, env=env)
        _wait_line(daemon, "ftc run: vehicle")
        sitl = spawn("ftc-sitl", ftc_argv(*sitl_args, "--listen", f"udpout:127.0.0.1:{p}",
                                          "--stop-at", repr(stop_s)), run_dir)
        _wait_line(sitl, "ftc sitl:")
        ports = {"vehicle": p, "gcs": q}
    else:
        sitl = spawn("ftc-sitl", ftc_argv(*sitl_args, "--listen", "udpin:127.0.0.1:0",
                                          "--stop-at", repr(stop_s + 0.3)), run_dir)
        port = wait_for_listen_port(sitl)
        daemon = spawn("ftc-run", ftc_argv("run", "--connect", f"udpout:127.0.0.1:{port}", "--log-dir",
                                           str(run_dir), "--stop-at", repr(stop_s), *signed), run_dir, env=env)
        ports = {"sitl": port}
    t0 = time.monotonic()  # the SITL's vehicle time started about now
    _rt_priority(sitl.popen.pid)
    return sitl, daemon, ports, t0


def _send_fuzz(sets, ports: dict[str, int], rate: float, label: str) -> tuple[dict[str, int], float]:
    """Send each target's datagrams at ``rate`` from its own socket; progress on stderr."""
    from sitl.bench import send_at_rate

    stop, sent = threading.Event(), {t: 0 for t in sets}
    threads = [threading.Thread(target=send_at_rate, daemon=True,
                                args=(("127.0.0.1", ports[t]), sets[t].datagrams, rate, stop, sent, t))
               for t in sets]
    t0 = time.monotonic()
    for th in threads:
        th.start()
    total = sum(len(s.datagrams) for s in sets.values())
    while any(th.is_alive() for th in threads):
        next(th for th in threads if th.is_alive()).join(1.0)
        done = sum(sent.values())
        print(f"ftc bench fuzz: {label}: {done}/{total} datagrams sent "
              f"({done / max(1e-9, time.monotonic() - t0):.0f}/s)", file=sys.stderr, flush=True)
    return dict(sent), time.monotonic() - t0


def _observed_daemon(stopped: dict, sitl_summary: dict, gcs_sent: int, targets) -> dict[str, dict[str, int]]:
    """The live counters with the genuine traffic subtracted."""
    from ftc_service.harness.fuzz_data import DAEMON_PREDICTED, GCS_PREDICTED

    def get(key: str) -> int:
        if key.startswith("input_drops."):
            return stopped["input_drops"][key.split(".", 1)[1]]
        return stopped[key]

    out = {}
    if "vehicle" in targets:
        vehicle = {k: get(k) for k in DAEMON_PREDICTED}
        vehicle["vehicle_received"] -= sitl_summary["sent"]  # every genuine packet is accepted
        out["vehicle"] = vehicle
    if "gcs" in targets:
        gcs = {k: get(k) for k in GCS_PREDICTED}
        gcs["gcs_received"] -= gcs_sent  # (a GCS HEARTBEAT is not relayed to the vehicle)
        out["gcs"] = gcs
    return out


def _finish(sitl, daemon, kind: str, stop_s: float) -> tuple[int | None, int | None]:
    if kind == "daemon":  # the vehicle stops first (its packets all reach the daemon), then SIGTERM
        sitl_rc = sitl.wait(stop_s + 60.0)
        time.sleep(0.2)
        return sitl_rc, daemon.stop()
    daemon_rc = daemon.wait(stop_s + 60.0)  # the daemon stops at stop_s, the SITL 0.3 s later
    return sitl.wait(30.0), daemon_rc


def _rig_key(run_dir: Path, signed: bool) -> tuple[Path | None, bytes | None]:
    """A new signing key in ``run_dir`` and its bytes, if ``signed`` (else None, None)."""
    from ftc_link.signing import load_key_file, write_key_file

    key_file = None
    if signed:
        key_file = run_dir / "signing.key"
        write_key_file(key_file)
    key = load_key_file(key_file) if key_file else None
    return key_file, key


def _replays(kind: str, sets: dict[str, Any], key: bytes | None, esc: bool) -> dict[str, Any]:
    """What the rig's targets should count for these datagram ``sets``, by replaying them in process."""
    from ftc_service.harness.fuzz_data import replay_daemon, replay_sitl

    if kind == "sitl":
        return {"sitl": replay_sitl(sets["sitl"].datagrams, key, esc_hz=100.0 if esc else 0.0)}
    v, g = replay_daemon(sets["vehicle"].datagrams if "vehicle" in sets else [],
                         sets["gcs"].datagrams if "gcs" in sets else [], key, key)
    return {"vehicle": v, "gcs": g}


def _read_run(run_dir: Path, sitl: Any) -> tuple[list[Any], list[Any], Any, dict[str, Any]]:
    """The run's events, truth records, the daemon's ``stopped`` event (or None) and the SITL's summary."""
    from ftc_service.control.events import read_events

    events = read_events(run_dir / "events.jsonl")
    truth = read_events(run_dir / "truth.jsonl")
    stopped = next((e for e in reversed(events) if e["kind"] == "stopped"), None)
    sitl_lines = sitl.stdout().strip().splitlines()
    sitl_summary = json.loads(sitl_lines[-1]) if sitl_lines else {}
    return events, truth, stopped, sitl_summary


def run_rig(kind: str, opts: FuzzOptions, signed: bool, run_dir: Path) -> dict[str, Any]:
    """One hover with the fuzz of this rig's targets; the verdict and the comparison."""
    from ftc_service.harness.fuzz_data import Target, make_datagrams
    from ftc_service.harness.rig import stop_all

    targets = [t for t in opts.targets if (t == "sitl") == (kind == "sitl")]
    run_dir.mkdir(parents=True, exist_ok=True)
    key_file, key = _rig_key(run_dir, signed)
    label = f"{kind} rig, {'signed' if signed else 'unsigned'}"
    print(f"ftc bench fuzz: {label}: generating and replaying {opts.count} random + {opts.n_mutated} "
          f"mutated datagrams per target ({', '.join(targets)})", file=sys.stderr, flush=True)
    sets = {t: make_datagrams(Target(t), opts.seed, opts.count, opts.n_mutated, key) for t in targets}
    replays = _replays(kind, sets, key, opts.esc)
    stop_s = FUZZ_AT_S + 1.25 * opts.fuzz_s + 2.0
    sitl, daemon, ports, t0 = _start_rig(kind, run_dir, key_file, stop_s, opts.esc)
    procs, gcs = [daemon, sitl], None
    try:
        if kind == "daemon":
            gcs = _GenuineGcs(ports["gcs"], key)
            gcs.start()
        time.sleep(max(0.0, t0 + FUZZ_AT_S - time.monotonic()))
        sent, wall_s = _send_fuzz(sets, ports, opts.rate, label)
        alive = {"ftc-run": daemon.poll() is None, "ftc-sitl": sitl.poll() is None}
        fuzz_end_s = time.monotonic() - t0
        if gcs is not None:
            gcs.stop.set()
            gcs.join(3.0)
        sitl_rc, daemon_rc = _finish(sitl, daemon, kind, stop_s)
    finally:
        if gcs is not None:
            gcs.stop.set()
        stop_all(procs)
    events, truth, stopped, sitl_summary = _read_run(run_dir, sitl)
    result: dict[str, Any] = {
        "rig": kind, "signed": signed, "targets": targets, "rate_per_s": opts.rate,
        "sent": sent, "send_wall_s": round(wall_s, 2),
        "rate_achieved_per_s": {t: round(n / wall_s, 1) for t, n in sent.items()},
        "alive_at_fuzz_end": alive, "exit_codes": {"ftc-run": daemon_rc, "ftc-sitl": sitl_rc},
        "tracebacks": [p.name for p in procs if "Traceback" in p.stderr()],
        "fault_isolated": [e for e in events if e["kind"] == "fault_isolated"],
        "crash": [r for r in truth if r["kind"] in ("crash", "esc_failsafe")],
        "altitude_error_m": altitude_error_m(run_dir / "state.csv", FUZZ_AT_S - 1.0, min(fuzz_end_s, stop_s)),
        "core_errors": stopped and stopped.get("core_errors"),
        "input_drops": stopped and stopped.get("input_drops"),
        "sitl_flood_dropped": sitl_summary.get("flood_dropped"),
    }
    result["comparison"] = _compare(kind, replays, stopped, sitl_summary, gcs.sent if gcs else 0, targets)
    result["verdict"] = _verdict(result)
    return result


def _compare(kind, replays, stopped, sitl_summary, gcs_sent, targets) -> dict[str, Any]:
    from ftc_service.harness.fuzz_data import SITL_PREDICTED

    if stopped is None or not sitl_summary:
        return {"error": "no stopped event or no SITL summary: nothing to compare"}
    out: dict[str, Any] = {}
    if kind == "sitl":
        observed = {k: sitl_summary[k] for k in SITL_PREDICTED}
        observed["received"] -= stopped["vehicle_sent"]  # the daemon's packets, all accepted
        dropped = sitl_summary["kernel_dropped"] + sitl_summary["flood_dropped"]
        r = replays["sitl"]
        out["sitl"] = compare_counters(r.counters, observed, dropped, r.max_per_datagram)
        return out
    observed = _observed_daemon(stopped, sitl_summary, gcs_sent, targets)
    # after a stall of its loop the daemon handles only the newest queued telemetry of each
    # kind (backlog_dropped): those messages were parsed, never handled
    drops = {"vehicle": stopped["vehicle_kernel_dropped"] + stopped.get("backlog_dropped", 0),
             "gcs": stopped.get("gcs_kernel_dropped", 0) + stopped.get("gcs_source_limited", 0)
             + stopped.get("gcs_queue_dropped", 0) + stopped.get("gcs_forward_limited", 0)}
    for t in targets:
        r = replays[t]
        out[t] = compare_counters(r.counters, observed[t], drops[t], r.max_per_datagram)
    out["not_predicted"] = ("input_drops quarantined / position_* / esc_time, vehicle_stale: they depend on "
                            "the live vehicle clock; to_gcs, gcs_rate_limited: on the relay's wall-clock rates")
    return out


def _verdict(r: dict[str, Any]) -> dict[str, bool]:
    err = r["altitude_error_m"]
    v = {"alive": all(r["alive_at_fuzz_end"].values()) and all(c == 0 for c in r["exit_codes"].values())
         and not r["tracebacks"],
         "no_false_isolation": not r["fault_isolated"], "no_crash": not r["crash"],
         "hover_within_0_2_m": err is not None and err <= MAX_ALTITUDE_ERROR_M,
         "counters_equal_replay": "error" not in r["comparison"]
         and all(c["ok"] for k, c in r["comparison"].items() if isinstance(c, dict))}
    v["pass"] = all(v.values())
    return v


def run_fuzz(opts: FuzzOptions, out_dir: Path) -> dict[str, Any]:
    """Every rig the targets need, unsigned and/or signed; the results by run name."""
    rigs = [k for k in ("daemon", "sitl") if any((t == "sitl") == (k == "sitl") for t in opts.targets)]
    runs = {}
    for signed in opts.signed:
        for kind in rigs:
            name = f"{kind}-{'signed' if signed else 'unsigned'}"
            runs[name] = run_rig(kind, opts, signed, out_dir / name)
    return {"count_random": opts.count, "count_mutated": opts.n_mutated, "rate_per_s": opts.rate,
            "seed": opts.seed, "runs": runs, "pass": all(r["verdict"]["pass"] for r in runs.values())}


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = subparsers.add_parser(
        "fuzz", help="seeded random and mutated datagrams at the daemon's and the SITL's ports in a hover",
        description="Hover a realtime SITL at 1 m with the daemon and send seeded random and mutated "
        "datagrams to the daemon's vehicle port, its GCS port and the SITL's port; report per run whether "
        "both processes lived, no motor was isolated, the vehicle kept 1 m within 0.2 m, and whether the "
        "counters equal an offline replay of the same datagrams (docs/daemon.md, `ftc bench fuzz`).")
    p.add_argument("--count", type=int, default=100_000, help="random datagrams per target [%(default)s]")
    p.add_argument("--mutated", type=int, help="mutated datagrams per target (default: --count)")
    p.add_argument("--rate", type=float, default=4000.0, help="datagrams/s per target port [%(default)s]")
    p.add_argument("--seed", type=int, default=1, help="fuzz seed [%(default)s]")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--signed", dest="signed", action="store_const", const=(True,), help="signed links only")
    mode.add_argument("--unsigned", dest="signed", action="store_const", const=(False,), help="unsigned only")
    mode.add_argument("--both", dest="signed", action="store_const", const=(False, True),
                      help="unsigned, then signed (the default)")
    p.add_argument("--targets", default="vehicle,gcs,sitl", help="comma-separated of vehicle, gcs, sitl "
                   "[%(default)s]")
    p.add_argument("--no-esc", action="store_true", help="hover without rpm telemetry (use_esc = false)")
    p.add_argument("--out", type=Path, help="run directory (default: a new temporary one, kept)")
    p.add_argument("--json", action="store_true", help="print the whole result as JSON (default: a summary)")
    p.set_defaults(func=run_cli, signed=(False, True))


def run_cli(args: argparse.Namespace) -> int:
    import tempfile

    targets = tuple(t.strip() for t in args.targets.split(",") if t.strip())
    mutated = args.count if args.mutated is None else args.mutated
    if (not targets or set(targets) - {"vehicle", "gcs", "sitl"} or args.count < 0 or mutated < 0
            or args.count + mutated == 0 or not 0 < args.rate <= 50_000):
        print("ftc bench fuzz: --targets is a list of vehicle, gcs, sitl; --count/--mutated >= 0 (not both 0); "
              "--rate in (0, 50000]", file=sys.stderr)
        return 2
    opts = FuzzOptions(count=args.count, mutated=mutated, rate=args.rate, seed=args.seed,
                       signed=args.signed, targets=targets, esc=not args.no_esc)
    out_dir = args.out or Path(tempfile.mkdtemp(prefix="ftc-fuzz-"))
    result = run_fuzz(opts, out_dir)
    result["out"] = str(out_dir)
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        for name, r in result["runs"].items():
            cmp_ = {t: c["ok"] for t, c in r["comparison"].items() if isinstance(c, dict) and "ok" in c}
            print(f"{name}: {'PASS' if r['verdict']['pass'] else 'FAIL'} {r['verdict']} sent={r['sent']} "
                  f"altitude_error_m={r['altitude_error_m']} counters_ok={cmp_}")
        print(f"logs in {out_dir}")
    return 0 if result["pass"] else 1
