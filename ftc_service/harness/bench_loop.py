"""``ftc bench loop``: the daemon's control loop against the SITL, as separate processes.

Two measurements, one JSON document on stdout (progress on stderr):

``lockstep``
    The ``ftc demo`` run of a scenario (the paper's by default; faults injected by
    ``ftc inject``): wall time of the flight from the daemon's first to its last control
    period, the real-time factor, the mean round trip per period (both processes), the
    daemon's time from ATTITUDE arrival to its command leaving (median, p99, max) and
    the SITL's time per lockstep command.
``signing``
    The same lockstep run unsigned and signed (MAVLink 2 signing on the vehicle link),
    alternating, ``--repeat`` times each, in one bench run so both see the same machine:
    the flight wall times, their medians and the ratio signed / unsigned, and the median
    of the per-round ratios (each round's two runs are back to back, so they share the
    machine's load more closely than runs far apart); the CPU seconds of all the rig's
    processes per run (start-up included) and their ratio; the per-period processing
    time (daemon's arrival-to-command median + SITL's step median) in each mode.
``realtime``
    ``ftc sitl --realtime`` at a 500 Hz control rate (``--rate-hz``) and the daemon with
    ``control_period_s`` = 1/rate, hovering for ``--realtime-s`` seconds, once per
    ``--rt-priority`` value (the daemon's ``rt_priority`` setting; 0 = normal
    scheduling), one after the other so the two scheduling modes are compared on the
    same machine: arrival -> command latency (median, p99, max), periods whose command
    left later than one period after its ATTITUDE arrived (``late_periods``), and
    ATTITUDE stamps missing from the stream (``missed_periods``), false isolations, the
    daemon's own stalls (``loop_overruns``, ``longest_stall_s``) and the true altitude
    error over the hover from the SITL's ``state.csv``. ``--load N`` runs N busy processes
    (one per core: ``--load 2`` here) beside the rig for the whole realtime run, the
    competing load of a busy companion computer.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = [
    "bench_lockstep", "bench_realtime", "bench_signing", "busy_processes", "handler",
    "hover_altitude_error_m", "register",
]


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    parser = subparsers.add_parser(
        "loop", help="daemon + SITL over loopback: lockstep wall time, realtime latency",
        description="Run the daemon against the SITL as separate processes over loopback: the lockstep "
        "flight of a scenario (wall time, round trip) and a realtime hover at 500 Hz (latency from "
        "telemetry arrival to the motor command leaving, late and missed periods).")
    parser.add_argument("--scenario", default="paper-iros2015", metavar="FILE|NAME",
                        help="scenario of the lockstep run [%(default)s]")
    parser.add_argument("--rate-hz", type=float, default=500.0, help="realtime control rate [%(default)s]")
    parser.add_argument("--realtime-s", type=float, default=60.0,
                        help="realtime hover duration (wall s) [%(default)s]")
    parser.add_argument("--rt-priority", default="0,10", metavar="LIST",
                        help="the daemon's SCHED_FIFO priority in the realtime runs, one run per "
                        "comma-separated value (0: normal scheduling) [%(default)s]")
    parser.add_argument("--repeat", type=int, default=3,
                        help="lockstep runs per signing mode (signed and unsigned alternate) [%(default)s]")
    parser.add_argument("--load", type=int, default=0, metavar="N",
                        help="busy processes competing for the CPU during the realtime runs [0]")
    parser.add_argument("--skip-lockstep", action="store_true", help="only the realtime run")
    parser.add_argument("--skip-realtime", action="store_true", help="only the lockstep run")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="keep the run directories here (default: a temporary directory)")
    parser.set_defaults(func=handler)


def _log(line: str) -> None:
    print(f"bench loop: {line}", file=sys.stderr, flush=True)


def bench_lockstep(scenario: str, out_dir: Path, signing: bool = True) -> dict[str, Any]:
    """Fly the scenario in lockstep through ``ftc demo``'s rig; the figures."""
    import resource

    from ftc_service.harness.demo import fly_lockstep

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    run = fly_lockstep(scenario, out_dir, log=_log, signing=signing)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the rig's processes, all reaped
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    s, d = run.summary, run.daemon_stats
    periods = d.get("periods") or 0
    wall = d.get("flight_wall_s")
    return {
        "scenario": s["scenario"], "sim_time_s": s["sim_time_s"],
        "flight_wall_s": wall, "realtime_factor": s["realtime_factor"],
        "total_wall_s_with_process_start": s.get("total_wall_s"),
        "periods": periods,
        "round_trip_mean_us": round(wall / periods * 1e6, 1) if wall and periods else None,
        "daemon_latency_median_us": d.get("latency_median_us"),
        "daemon_latency_p99_us": d.get("latency_p99_us"),
        "daemon_latency_max_us": d.get("latency_max_us"),
        "sitl_step_median_us": run.sitl_stats.get("lockstep_step_median_us"),
        "sitl_step_p99_us": run.sitl_stats.get("lockstep_step_p99_us"),
        "processes_cpu_s": round(cpu_s, 3),
        "survived": s["survived"], "signed": signing,
        "isolations_correct": sum(bool(f.get("correct")) for f in s["faults"]),
        "faults": len(s["faults"]), "ok": run.ok,
    }


def bench_signing(scenario: str, base: Path, repeat: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """Lockstep runs unsigned and signed, alternating (the order flips each round);
    (the signing comparison, the first signed run's figures)."""
    import statistics

    walls: dict[bool, list[float]] = {False: [], True: []}
    cpus: dict[bool, list[float]] = {False: [], True: []}
    steps: dict[bool, list[float]] = {False: [], True: []}
    ok = True
    first_signed: dict[str, Any] = {}
    for k in range(repeat):  # one round = one run of each, back to back (similar machine load)
        for signing in ((False, True) if k % 2 == 0 else (True, False)):
            r = bench_lockstep(scenario, base / f"lockstep-{'signed' if signing else 'unsigned'}-{k + 1}", signing)
            ok &= bool(r["ok"])
            walls[signing].append(r["flight_wall_s"])
            cpus[signing].append(r["processes_cpu_s"])
            steps[signing].append((r["daemon_latency_median_us"] or 0.0) + (r["sitl_step_median_us"] or 0.0))
            if signing and not first_signed:
                first_signed = r
            _log(f"lockstep {'signed' if signing else 'unsigned'} run {k + 1}: {r['flight_wall_s']} s wall")
    med = {m: statistics.median(w) for m, w in walls.items()}
    return {
        "repeat": repeat, "unsigned_wall_s": walls[False], "signed_wall_s": walls[True],
        "unsigned_median_s": round(med[False], 3), "signed_median_s": round(med[True], 3),
        "ratio_signed_over_unsigned": round(med[True] / med[False], 4),
        "round_ratio_median": round(statistics.median(
            sg / us for sg, us in zip(walls[True], walls[False])), 4),
        "unsigned_cpu_s": cpus[False], "signed_cpu_s": cpus[True],
        "cpu_ratio_median": round(statistics.median(cpus[True]) / statistics.median(cpus[False]), 4),
        "per_period_us_unsigned": round(statistics.median(steps[False]), 1),
        "per_period_us_signed": round(statistics.median(steps[True]), 1),
        "all_runs_ok": ok,
    }, first_signed


def busy_processes(n: int) -> list:
    """Start ``n`` processes that spin on a CPU each until killed (the competing load)."""
    import subprocess

    return [subprocess.Popen([sys.executable, "-c", "while True: pass"],
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
            for _ in range(n)]


def hover_altitude_error_m(state_csv: Path, altitude_m: float, after_s: float,
                           before_s: float) -> float | None:
    """Largest |true height - plan altitude| in [after_s, before_s] of vehicle time, from
    the SITL's state.csv (columns ``t_s`` and ``z_m``, NED: height is -z)."""
    import csv

    if not state_csv.exists():
        return None
    worst = None
    with state_csv.open(newline="") as f:
        for row in csv.DictReader(f):
            t = float(row["t_s"])
            if after_s <= t <= before_s:
                err = abs(-float(row["z_m"]) - altitude_m)
                worst = err if worst is None else max(worst, err)
    return None if worst is None else round(worst, 4)


def bench_realtime(out_dir: Path, rate_hz: float, duration_s: float,
                   rt_priority: int = 0) -> dict[str, Any]:
    """Hover in realtime for ``duration_s`` at ``rate_hz``; latency and missed periods.

    ``rt_priority`` is the daemon's SCHED_FIFO priority (0: normal scheduling); the
    result's ``scheduler`` is what the daemon actually ran with.
    """
    from ftc_service.control.events import read_events
    from ftc_service.harness.rig import ftc_argv, spawn, stop_all, wait_for_listen_port, write_toml

    period = 1.0 / rate_hz
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in ("events.jsonl", "flight.tlog", "truth.jsonl", "state.csv", "state.json"):
        (out_dir / name).unlink(missing_ok=True)
    takeoff_s, total_s = 1.0, duration_s + 2.0
    write_toml(out_dir / "scenario-realtime.toml", {
        "name": "bench-realtime", "duration_s": total_s, "seed": 1,
        "flight": {"takeoff_s": takeoff_s, "altitude_m": 1.0, "land_s": total_s - 0.5},
        "sitl": {"control_period_s": period}})
    write_toml(out_dir / "daemon.toml", {
        "log_dir": str(out_dir), "stop_at_s": total_s, "residual_report_hz": 5.0,
        "rt_priority": rt_priority,
        "flight": {"takeoff_s": takeoff_s, "altitude_m": 1.0, "land_s": total_s - 0.5},
        "core": {"control_period_s": period}})
    sitl = spawn("ftc-sitl", ftc_argv(
        "sitl", "--realtime", "--listen", "udpin:127.0.0.1:0", "--scenario",
        str(out_dir / "scenario-realtime.toml"), "--log-dir", str(out_dir), "--json"), out_dir)
    procs = [sitl]
    try:
        port = wait_for_listen_port(sitl)
        daemon = spawn("ftc-run", ftc_argv("run", "--config", str(out_dir / "daemon.toml"),
                                           "--connect", f"udpout:127.0.0.1:{port}"), out_dir)
        procs.append(daemon)
        _log(f"realtime at {rate_hz:g} Hz for {total_s:g} s of vehicle time, rt_priority {rt_priority}")
        daemon.wait(total_s + 60.0)
    finally:
        codes = stop_all(procs)
    events = read_events(out_dir / "events.jsonl") if (out_dir / "events.jsonl").exists() else []
    d: dict[str, Any] = next((e for e in reversed(events) if e.get("kind") == "stopped"), {})
    truth = read_events(out_dir / "truth.jsonl") if (out_dir / "truth.jsonl").exists() else []
    return {
        "rate_hz": rate_hz, "rt_priority": rt_priority, "scheduler": d.get("scheduler"),
        "vehicle_time_s": d.get("vehicle_time_s"), "periods": d.get("periods"),
        "latency_median_us": d.get("latency_median_us"), "latency_p99_us": d.get("latency_p99_us"),
        "latency_max_us": d.get("latency_max_us"), "late_periods": d.get("late_periods"),
        "missed_periods": d.get("missed_periods"), "telemetry_losses": d.get("telemetry_losses"),
        "crashed": any(r.get("kind") == "crash" for r in truth),
        "esc_failsafes": sum(r.get("kind") == "esc_failsafe" for r in truth),
        "false_alarms": sum(e.get("kind") == "fault_isolated" for e in events),
        "loop_overruns": len(stalls := [e.get("stall_s") or 0.0 for e in events
                                        if e.get("kind") == "loop_overrun"]),
        "longest_stall_s": max(stalls, default=None),
        "max_altitude_error_m": hover_altitude_error_m(out_dir / "state.csv", 1.0, takeoff_s + 5.0,
                                                       total_s - 1.0),
        "exit_codes": codes,
    }


def handler(args: argparse.Namespace) -> int:
    if args.rate_hz <= 0 or args.realtime_s <= 0:
        print("ftc bench loop: --rate-hz and --realtime-s must be > 0", file=sys.stderr)
        return 2
    if args.load < 0:
        print("ftc bench loop: --load must be >= 0", file=sys.stderr)
        return 2
    if args.repeat < 1:
        print("ftc bench loop: --repeat must be >= 1", file=sys.stderr)
        return 2
    try:
        priorities = [int(x) for x in args.rt_priority.split(",")]
        if not priorities or not all(0 <= p <= 99 for p in priorities):
            raise ValueError
    except ValueError:
        print(f"ftc bench loop: --rt-priority {args.rt_priority!r}: expected integers in 0..99, "
              "comma-separated", file=sys.stderr)
        return 2
    tmp = None
    base = args.out
    if base is None:
        tmp = tempfile.TemporaryDirectory(prefix="ftc-bench-loop-")
        base = Path(tmp.name)
    result: dict[str, Any] = {}
    t0 = time.monotonic()
    try:
        if not args.skip_lockstep:
            result["signing"], result["lockstep"] = bench_signing(args.scenario, base, args.repeat)
            _log(f"lockstep: signed / unsigned median wall time "
                 f"{result['signing']['ratio_signed_over_unsigned']}")
        if not args.skip_realtime:
            runs = result["realtime"] = []
            result["load_processes"] = args.load
            load = busy_processes(args.load)
            try:
                for prio in priorities:
                    runs.append(bench_realtime(base / f"realtime-rt{prio}", args.rate_hz, args.realtime_s, prio))
                    _log(f"realtime, rt_priority {prio} ({runs[-1]['scheduler']}): p99 "
                         f"{runs[-1]['latency_p99_us']} us, {runs[-1]['late_periods']} late periods, "
                         f"{runs[-1]['false_alarms']} false isolations")
            finally:
                for proc in load:
                    proc.kill()
                    proc.wait()
    finally:
        if tmp is not None:
            tmp.cleanup()
    result["bench_wall_s"] = round(time.monotonic() - t0, 2)
    print(json.dumps(result, indent=2))
    return 0
