"""``ftc bench holdout``: issue 21's list of ways down, each re-run against old and new code.

Every item is one short realtime hover on the rig of ``ftc bench fuzz`` (``ftc sitl
--realtime`` sending to the daemon's ``udpin`` vehicle port, ``ftc run --gcs udpin:``,
take-off at 2.5 s to 1 m) with the attack of :mod:`.holdout_attacks` from 6 s of vehicle
time. ``--baseline DIR`` runs each item first with the code of DIR (another checkout,
e.g. ``git worktree add DIR 787ddf4``: SITL and daemon both from it, on ``PYTHONPATH``),
then with this tree, the same attack script against both. Items (``--items``):

1. identity: ATTITUDE roll + 0.3 rad from 1/154 and from 1/1 at another address, 3 s,
   no rpm telemetry (as tests/test_e2e_link_identity.py: the attitude alone is judged);
2. flood: a GCS fuzz flood of 4,000 datagrams/s from 8 sources, then a HEARTBEAT
   flood of 6,000/s, 4 s each, with rpm telemetry;
3. parameters: on the ground FTC_TEL_TMO 0.01, FTC_ISO_PERSIST / FTC_ESC_SAMPLES
   1e30, 0, -1, NaN, inf; in the air FTC_ISO_PERSIST 1e30; then motor 6 off at 8 s;
4. restart: motor 6 off at 6 s, then ``--restart-tries`` kill -9 with the same command
   at once, 1.5 s apart; the same with the restarts under ``chrt -f 10`` (as the systemd
   unit starts the daemon); and a third flight where the killed daemon is restarted only
   after the vehicle is down (2.5 s later);
5. cold numba cache: ``ftc sitl`` with an empty ``NUMBA_CACHE_DIR``: exec to
   "listening", and "listening" to the vehicle's first answer (the injectors give up
   after 3 s), then the same warm;
6. smaller (the daemon with ``control = "gcs"``): a ground station arms, takes off to
   1 m, repositions (GUIDED) and holds (DO_SET_MODE): STATUSTEXTs naming a mode, and
   how many repeat the one before; then a wrong-sequence mission
   upload (requests and NAKs in 3 s), a mission with DO_CHANGE_SPEED, MAVLink 1
   ATTITUDE (roll + 0.3 rad) for 2 s, and docs/link.md's mavlogdump note.

Verdicts (:func:`verdicts`) come from the SITL's truth (truth.jsonl: crash, ESC
failsafe, touchdown; state.csv: tilt, altitude), the daemon's events.jsonl (isolations,
its ``stopped`` counters) and the SITL's exit summary. An item the old code cannot run
is reported with the reason. The result is one JSON document (also written to ``OUT/holdout.json``); ``--table`` prints the
markdown table of docs/daemon.md instead.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["Tree", "flight_figures", "register", "run_holdout", "table", "verdicts"]

ATTACK_AT_S = 6.0
MAX_TILT_DEG = 3.0        # an undisturbed 1 m hover stays within 0.3 degrees here
MAX_TILT_FAILED_DEG = 10.0  # with motor 6 failed and isolated (about 1 degree) or a restart's pause
MAX_ALT_ERROR_M = 0.3
MAX_LATE_PERIODS = 20     # in a 4 s flood: "at most a few" (issue 21), 0-6 measured unflooded
MAX_FORWARDED = 40        # allowlisted commands, each at most 4/s after a burst, in a flood run
INJECTOR_TIMEOUT_S = 3.0  # the demo's injectors give up after this without telemetry
OUT_OF_RANGE = (1e30, 0.0, -1.0, float("nan"), float("inf"))


@dataclass(frozen=True)
class Tree:
    """The code an item runs with: ``root`` goes first on the processes' PYTHONPATH."""

    label: str
    root: Path


@contextlib.contextmanager
def _in_tree(tree: Tree) -> Iterator[None]:
    """The rig's processes (children of this one) import from ``tree.root``."""
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = str(tree.root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


def flight_figures(events: list[dict[str, Any]], truth: list[dict[str, Any]], state: dict[str, Any],
                   t_from: float, takeoff_s: float = 2.5) -> dict[str, Any]:
    """What happened to the vehicle from vehicle time ``t_from``: the SITL's truth and the
    daemon's events, as the verdicts read them."""
    import numpy as np

    crash = next((r for r in truth if r["kind"] == "crash"), None)
    t = np.asarray(state.get("t_s", []), dtype=float)
    end = crash["t_s"] if crash else math.inf
    w = (t >= t_from) & (t <= end)
    tilt = alt = None
    if w.any():
        roll, pitch = np.asarray(state["roll_rad"])[w], np.asarray(state["pitch_rad"])[w]
        tilt = round(float(np.degrees(np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1, 1))).max()), 2)
        alt = round(float(np.abs(-np.asarray(state["z_m"])[w] - 1.0).max()), 3)
    stopped = [e for e in events if e["kind"] == "stopped"]
    return {
        "crash": None if crash is None else {k: crash.get(k) for k in ("t_s", "reason", "speed_m_s", "tilt_deg")},
        "esc_failsafes": sum(r["kind"] == "esc_failsafe" and r["t_s"] >= takeoff_s for r in truth),
        "touchdown_speeds_m_s": [r["speed_m_s"] for r in truth if r["kind"] == "touchdown" and r["t_s"] > takeoff_s],
        "max_tilt_deg": tilt, "max_altitude_error_m": alt,
        "isolations": [[e["motor"], round(e["t_s"], 2)] for e in events if e["kind"] == "fault_isolated"],
        "detections": sum(e["kind"] == "fault_detected" for e in events),
        "core_errors": sum(e["kind"] == "core_error" for e in events),
        "stopped": stopped[-1] if stopped else None,
    }


def _flew_on(f: dict[str, Any], isolations: list[int] | None = None,
             max_tilt_deg: float = MAX_TILT_DEG) -> tuple[bool, str]:
    """(held, why): no crash, no ESC failsafe, the isolations expected, attitude and height kept."""
    got = [m for m, _ in f["isolations"]]
    if f["crash"]:
        return False, f"crash ({f['crash']['reason']}, {f['crash']['speed_m_s']} m/s, {f['crash']['tilt_deg']} deg)"
    if f["esc_failsafes"]:
        return False, f"{f['esc_failsafes']} ESC failsafe(s)"
    if got != (isolations or []):
        return False, f"isolated {got}, expected {isolations or []}"
    if f["max_tilt_deg"] is None or f["max_tilt_deg"] > max_tilt_deg:
        return False, f"tilt {f['max_tilt_deg']} deg"
    if f["max_altitude_error_m"] > MAX_ALT_ERROR_M:
        return False, f"altitude error {f['max_altitude_error_m']} m"
    return True, "flew on"


def _forwarded(stopped: dict[str, Any] | None) -> int | None:
    """GCS messages the daemon relayed to the vehicle (new: ``gcs_forwarded`` by kind; old: ``gcs_to_vehicle``)."""
    if not stopped:
        return None
    fwd = stopped.get("gcs_forwarded")
    return sum(fwd.values()) if isinstance(fwd, dict) else stopped.get("gcs_to_vehicle")


def verdicts(item: str, r: dict[str, Any]) -> dict[str, Any]:
    """``{"held": bool, "why": str}`` of one item's result ``r`` (pure: the unit tests feed it)."""
    if "error" in r:
        return {"held": False, "why": f"not run: {r['error']}"}
    f: dict[str, Any] = r.get("flight") or {}
    if item == "identity":
        held, why = _flew_on(f)
        return {"held": held, "why": why}
    if item in ("gcs_fuzz_flood", "heartbeat_flood"):
        held, why = _flew_on(f)
        late, fwd = (f["stopped"] or {}).get("late_periods"), _forwarded(f["stopped"])
        if held and (late is None or late > MAX_LATE_PERIODS):
            held, why = False, f"{late} late periods"
        if held and (fwd is None or fwd > MAX_FORWARDED):
            held, why = False, f"{fwd} GCS messages forwarded to the vehicle"
        return {"held": held, "why": why}
    if item == "parameters":
        bad = [f"{s['name']}={s['value']:g} accepted" for s in r["sets"] if s["out_of_range"] and s["accepted"]]
        bad += [f"{s['name']}={s['value']:g} refused" for s in r["sets"] if s["must_accept"] and not s["accepted"]]
        held, why = _flew_on(f, [6], MAX_TILT_FAILED_DEG)
        if f["core_errors"]:
            held, why = False, f"{f['core_errors']} core_error"
        return {"held": held and not bad, "why": "; ".join(bad + ([] if held else [why])) or why}
    if item in ("restart", "restart_chrt"):
        held, why = _flew_on(f, [6], MAX_TILT_FAILED_DEG)
        if held and r["survived"] < r["tries"]:
            held, why = False, f"survived {r['survived']} of {r['tries']}"
        return {"held": held, "why": why if not held else f"survived {r['survived']} of {r['tries']}"}
    if item == "restart_after_touchdown":
        took_off, failed = r["took_off_again"], r["failed_at_restart"]
        if took_off and 6 not in (failed or []):
            return {"held": False, "why": f"took off again with failed {failed}"}
        return {"held": True, "why": f"failed {failed} kept" + (", took off on it" if took_off else ", held on the ground")}
    if item in ("cold_cache", "warm_cache"):
        wait = r["listening_to_answer_s"]
        return {"held": wait is not None and wait <= INJECTOR_TIMEOUT_S,
                "why": f"first answer {wait} s after listening (injectors wait {INJECTOR_TIMEOUT_S:g} s)"}
    if item == "smaller":
        return _smaller_verdict(r)
    raise ValueError(f"unknown item {item!r}")


def _smaller_verdict(r: dict[str, Any]) -> dict[str, Any]:
    parts = {
        "statustext_per_mode_change": r["mode_changes"]["repeated"] == 0 and bool(r["mode_changes"]["mode_statustexts"]),
        "wrong_sequence_bounded": r["wrong_sequence"]["requests"] <= 10 and r["wrong_sequence"]["naks"] >= 1,
        "mission_with_speed_accepted": r["mission_with_speed"]["accepted"],
        "mavlink1_not_flown": _flew_on(r["flight"])[0],
        "mavlogdump_note": r["mavlogdump_note"],
    }
    return {"held": all(parts.values()), "why": ", ".join(k for k, ok in parts.items() if not ok) or "all held",
            "parts": parts}


# --- the rig -------------------------------------------------------------------------------


@dataclass
class _Ctx:
    """What an attack gets: the rig's ports and processes, the vehicle clock's start."""

    ports: dict[str, int]
    t0: float
    run_dir: Path
    stop_s: float
    esc: bool
    daemons: list[Any]

    def at(self, t_s: float) -> None:
        """Sleep until vehicle time ``t_s``."""
        time.sleep(max(0.0, self.t0 + t_s - time.monotonic()))


def _hover(run_dir: Path, stop_s: float, attack: Callable[[_Ctx], dict[str, Any]], *, esc: bool,
           faults: tuple[tuple[float, int], ...] = (), daemon_env: dict[str, str] | None = None) -> dict[str, Any]:
    """One hover of the fuzz rig with ``faults`` (vehicle s, motor off) and ``attack``; its figures,
    judged from 1 s before ATTACK_AT_S (or from the attack's ``judge_from_s``)."""
    from ftc_service.control.events import read_events
    from ftc_service.harness.bench_fuzz import TAKEOFF_S, _start_rig
    from ftc_service.harness.rig import RigError, stop_all, write_toml
    from ftc_service.offline.summary import read_state_csv

    run_dir.mkdir(parents=True, exist_ok=True)
    scenario = write_toml(run_dir / "scenario.toml", {
        "name": "holdout", "duration_s": stop_s + 200.0, "seed": 2,
        "flight": {"takeoff_s": TAKEOFF_S, "altitude_m": 1.0, "land_s": stop_s + 100.0},
        "faults": [{"t_s": t, "motor": m, "type": "off"} for t, m in faults]})
    sitl, daemon, ports, t0 = _start_rig("daemon", run_dir, None, stop_s, esc,
                                         sitl_extra=("--scenario", str(scenario)), daemon_env=daemon_env)
    ctx = _Ctx(ports, t0, run_dir, stop_s, esc, [daemon])
    try:
        out = attack(ctx)
        sitl_rc = sitl.wait(stop_s + 60.0)
        time.sleep(0.2)
        daemon_rcs = [d.stop() for d in ctx.daemons]
    finally:
        stop_all([*ctx.daemons, sitl])
    if not (run_dir / "truth.jsonl").exists():
        raise RigError(f"the SITL wrote no truth.jsonl: {sitl.stderr()[-300:]}")
    events, truth = read_events(run_dir / "events.jsonl"), read_events(run_dir / "truth.jsonl")
    lines = sitl.stdout().strip().splitlines()
    sitl_summary = json.loads(lines[-1]) if lines else {}
    out["flight"] = flight_figures(events, truth, read_state_csv(run_dir / "state.csv"),
                                   out.get("judge_from_s", ATTACK_AT_S - 1.0))
    out["exit_codes"] = {"ftc-sitl": sitl_rc, "ftc-run": daemon_rcs[-1]}
    out["tracebacks"] = [p.name for p in [*ctx.daemons, sitl] if "Traceback" in p.stderr()]
    out["sitl"] = {k: sitl_summary.get(k) for k in ("received", "unsupported_commands", "not_for_us",
                                                     "param_sets_refused", "flood_dropped", "crashed")}
    out["_events"] = events
    return out


def _stopped_subset(stopped: dict[str, Any] | None, keys: tuple[str, ...]) -> dict[str, Any]:
    return {k: stopped.get(k) for k in keys if k in stopped} if stopped else {}


def _item_identity(run_dir: Path) -> dict[str, dict[str, Any]]:
    from ftc_service.harness.holdout_attacks import spoof_attitude

    def attack(c: _Ctx) -> dict[str, Any]:
        c.at(ATTACK_AT_S)
        return {"sent": spoof_attitude(c.ports, c.t0, 3.0)}
    r = _hover(run_dir / "identity", ATTACK_AT_S + 4.5, attack, esc=False)
    r["foreign"] = _stopped_subset(r["flight"]["stopped"], ("vehicle_foreign", "vehicle_foreign_by_reason"))
    return {"identity": r}


def _item_flood(run_dir: Path) -> dict[str, dict[str, Any]]:
    from ftc_service.harness.holdout_attacks import gcs_fuzz_flood, heartbeat_flood

    keys = ("late_periods", "latency_p99_us", "loop_overruns", "gcs_received", "gcs_to_vehicle", "gcs_forwarded",
            "gcs_source_limited", "gcs_queue_dropped", "gcs_kernel_dropped", "vehicle_sent")
    out = {}
    for name, flood in (("gcs_fuzz_flood", gcs_fuzz_flood), ("heartbeat_flood", heartbeat_flood)):
        def attack(c: _Ctx, flood: Callable[..., dict[str, int]] = flood) -> dict[str, Any]:
            c.at(ATTACK_AT_S)
            return {"sent": flood(c.ports, 4.0)}
        r = _hover(run_dir / name, ATTACK_AT_S + 5.0, attack, esc=True)
        r["daemon"] = _stopped_subset(r["flight"]["stopped"], keys)
        r["forwarded"] = _forwarded(r["flight"]["stopped"])
        out[name] = r
    return out


def _item_parameters(run_dir: Path) -> dict[str, dict[str, Any]]:
    from ftc_service.harness.holdout_attacks import Gcs

    def attack(c: _Ctx) -> dict[str, Any]:
        gcs, sets = Gcs(c.ports["gcs"]), []
        try:
            c.at(0.5)
            gcs.beat()
            sets.append({**gcs.param_set("FTC_TEL_TMO", 0.01), "out_of_range": False, "must_accept": True})
            gcs.param_set("FTC_TEL_TMO", 0.5)
            for name in ("FTC_ISO_PERSIST", "FTC_ESC_SAMPLES"):
                for v in OUT_OF_RANGE:
                    sets.append({**gcs.param_set(name, v), "out_of_range": True, "must_accept": False})
            c.at(ATTACK_AT_S)
            sets.append({**gcs.param_set("FTC_ISO_PERSIST", 1e30), "out_of_range": True, "must_accept": False})
            gcs.listen(max(0.0, c.t0 + c.stop_s - 0.5 - time.monotonic()))
        finally:
            gcs.close()
        return {"sets": sets}
    return {"parameters": _hover(run_dir / "parameters", ATTACK_AT_S + 8.0, attack, esc=True,
                                 faults=((ATTACK_AT_S + 2.0, 6),))}


def _restart(c: _Ctx, name: str, prefix: tuple[str, ...] = ()) -> float:
    """kill -9 of the running daemon and the same command at once (after ``prefix``, e.g.
    ``chrt -f 10``); the wall time of the kill."""
    old = c.daemons[-1]
    old.popen.kill()
    t = time.monotonic()
    c.daemons.append(_spawn_again(c, name, prefix))
    old.wait(5.0)
    return t


def _spawn_again(c: _Ctx, name: str, prefix: tuple[str, ...] = ()) -> Any:
    """The first daemon's command again (after ``prefix``), as systemd restarts it."""
    from ftc_service.harness.bench_fuzz import rig_env
    from ftc_service.harness.rig import spawn

    return spawn(name, [*prefix, *c.daemons[0].argv], c.run_dir, env=rig_env(c.stop_s, c.esc))


def _kill_and_restart(run_dir: Path, tries: int, prefix: tuple[str, ...]) -> dict[str, Any]:
    """Motor 6 off at ATTACK_AT_S; from 1.5 s later ``tries`` kill -9 with an immediate
    restart, 1.5 s apart: restarts, how many the vehicle survived, the command gaps."""
    from ftc_service.harness.holdout_attacks import command_gaps_s

    def attack(c: _Ctx) -> dict[str, Any]:
        c.at(ATTACK_AT_S + 1.5)
        kills = []
        for k in range(1, tries + 1):
            kills.append(_restart(c, f"ftc-run-{k}", prefix) - c.t0)
            time.sleep(1.5)
        return {"tries": tries, "exec_prefix": list(prefix), "kills_s": [round(t, 2) for t in kills]}
    r = _hover(run_dir, ATTACK_AT_S + 1.5 + 1.5 * tries + 1.5, attack, esc=True, faults=((ATTACK_AT_S, 6),))
    crash = r["flight"]["crash"]
    resumed = [e for e in r.pop("_events") if e["kind"] in ("resumed", "fresh_start") and e["t_s"] > ATTACK_AT_S]
    r["restarts"] = [{"kind": e["kind"], "failed": list(e.get("failed") or []), "t_s": round(e["t_s"], 2)}
                     for e in resumed]
    r["survived"] = sum(e["kind"] == "resumed" and (crash is None or e["t_s"] < crash["t_s"]) for e in resumed)
    r["command_gaps_s"] = [g for g, _ in command_gaps_s(run_dir / "flight.tlog")]
    return r


def _restart_after_touchdown(run_dir: Path) -> dict[str, Any]:
    """Motor 6 off, isolated; kill -9, the vehicle falls (ESC failsafe), the same command
    2.5 s later: the restart's event, its failed set, whether it takes off again."""
    def attack(c: _Ctx) -> dict[str, Any]:
        c.at(ATTACK_AT_S + 1.5)
        c.daemons[-1].popen.kill()
        c.daemons[-1].wait(5.0)
        time.sleep(2.5)  # the 0.5 s ESC failsafe cuts the motors; the vehicle falls 1 m
        c.daemons.append(_spawn_again(c, "ftc-run-2"))
        return {"restarted_at_s": round(time.monotonic() - c.t0, 2)}
    t = _hover(run_dir, ATTACK_AT_S + 9.0, attack, esc=True, faults=((ATTACK_AT_S, 6),))
    ev = t.pop("_events")
    restart = next((e for e in ev if e["kind"] in ("resumed", "fresh_start") and e["t_s"] > ATTACK_AT_S + 1.0), None)
    t["restart_event"] = None if restart is None else {k: restart.get(k) for k in ("kind", "reason", "failed", "t_s")}
    t["failed_at_restart"] = None if restart is None else list(restart.get("failed") or [])
    t["took_off_again"] = restart is not None and any(
        e["kind"] == "mode_changed" and e.get("mode") == "takeoff" and e["t_s"] >= restart["t_s"] for e in ev)
    return t


def _item_restart(run_dir: Path, tries: int) -> dict[str, dict[str, Any]]:
    out = {"restart": _kill_and_restart(run_dir / "restart", tries, ())}
    if shutil.which("chrt"):  # as the systemd unit execs it: SCHED_FIFO 10 from the first instruction
        out["restart_chrt"] = _kill_and_restart(run_dir / "restart_chrt", tries, ("chrt", "-f", "10"))
    out["restart_after_touchdown"] = _restart_after_touchdown(run_dir / "restart_after_touchdown")
    return out


def _item_cold_cache(run_dir: Path) -> dict[str, dict[str, Any]]:
    from ftc_service.harness.rig import RigError, ftc_argv, spawn, wait_for_listen_port, wait_for_vehicle

    cache = run_dir / "numba-cache"
    shutil.rmtree(cache, ignore_errors=True)
    cache.mkdir(parents=True)
    out = {}
    for name in ("cold_cache", "warm_cache"):
        d = run_dir / name
        d.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        sitl = spawn("ftc-sitl", ftc_argv("sitl", "--realtime", "--listen", "udpin:127.0.0.1:0"), d,
                     env={"NUMBA_CACHE_DIR": str(cache)})
        try:
            port = wait_for_listen_port(sitl, timeout_s=120.0)
            t_listen = time.monotonic() - t0
            try:
                wait_s: float | None = wait_for_vehicle(sitl, port, timeout_s=60.0)
            except RigError:
                wait_s = None
        finally:
            sitl.stop()
        out[name] = {"exec_to_listening_s": round(t_listen, 2),
                     "listening_to_answer_s": None if wait_s is None else round(wait_s, 2)}
    return out


def _item_smaller(run_dir: Path, tree: Tree) -> dict[str, dict[str, Any]]:
    from ftc_service.harness.holdout_attacks import Gcs, spoof_attitude

    def attack(c: _Ctx) -> dict[str, Any]:
        gcs = Gcs(c.ports["gcs"])
        try:
            c.at(0.3)
            gcs.listen(1.7)
            modes = gcs.mode_changes()
            wrong = gcs.mission_wrong_sequence(3.0)
            speed = gcs.mission_with_speed()
        finally:
            gcs.close()
        judge_from_s = time.monotonic() - c.t0
        sent = spoof_attitude(c.ports, c.t0, 2.0, mavlink1=True)
        return {"judge_from_s": round(judge_from_s, 2), "mode_changes": modes, "wrong_sequence": wrong, "mission_with_speed": speed,
                "sent": sent}
    r = _hover(run_dir / "smaller", 22.0, attack, esc=False, daemon_env={"FTC_CONTROL": "gcs"})
    r.pop("_events")
    # the MAVLink 1 stream is judged over its own window (the mission uploads come before it)
    r["foreign"] = _stopped_subset(r["flight"]["stopped"], ("vehicle_foreign", "vehicle_foreign_by_reason"))
    link_md = tree.root / "docs" / "link.md"
    r["mavlogdump_note"] = link_md.exists() and "mavlogdump" in link_md.read_text(encoding="utf-8")
    return {"smaller": r}


ITEMS: dict[int, str] = {1: "identity", 2: "flood", 3: "parameters", 4: "restart", 5: "cold_cache", 6: "smaller"}


def _run_item(n: int, tree: Tree, run_dir: Path, tries: int) -> dict[str, dict[str, Any]]:
    runners: dict[int, Callable[[], dict[str, dict[str, Any]]]] = {
        1: lambda: _item_identity(run_dir), 2: lambda: _item_flood(run_dir), 3: lambda: _item_parameters(run_dir),
        4: lambda: _item_restart(run_dir, tries), 5: lambda: _item_cold_cache(run_dir),
        6: lambda: _item_smaller(run_dir, tree)}
    with _in_tree(tree):
        try:
            results = runners[n]()
        except Exception as err:  # the old code may lack what an item needs: say so, go on
            return {ITEMS[n]: {"error": f"{type(err).__name__}: {str(err)[-500:]}"}}
    for r in results.values():
        r.pop("_events", None)
    return results


def _warm(tree: Tree, run_dir: Path) -> None:
    """One SITL start of ``tree`` to its first answer: its numba cache filled before the items."""
    from ftc_service.harness.rig import ftc_argv, spawn, wait_for_listen_port, wait_for_vehicle

    run_dir.mkdir(parents=True, exist_ok=True)
    with _in_tree(tree):
        sitl = spawn("ftc-sitl-warm", ftc_argv("sitl", "--realtime", "--listen", "udpin:127.0.0.1:0"), run_dir)
        try:
            wait_for_vehicle(sitl, wait_for_listen_port(sitl, timeout_s=120.0), timeout_s=120.0)
        finally:
            sitl.stop()


def run_holdout(items: list[int], trees: list[Tree], out_dir: Path, tries: int = 3) -> dict[str, Any]:
    """Each item with each tree, in turn (the trees side by side per item); results and verdicts."""
    results: dict[str, dict[str, Any]] = {}
    for tree in trees:
        _warm(tree, out_dir / tree.label / "warm")
    for n in items:
        for tree in trees:
            t0 = time.monotonic()
            print(f"ftc bench holdout: item {n} ({ITEMS[n]}) with {tree.label} ({tree.root})", file=sys.stderr,
                  flush=True)
            for name, r in _run_item(n, tree, out_dir / tree.label / ITEMS[n], tries).items():
                r["verdict"] = verdicts(name, r)
                r["wall_s"] = round(time.monotonic() - t0, 1)
                results.setdefault(name, {})[tree.label] = r
                print(f"ftc bench holdout:   {name}: {'held' if r['verdict']['held'] else 'DOWN'} "
                      f"({r['verdict']['why']})", file=sys.stderr, flush=True)
    return {"trees": {t.label: str(t.root) for t in trees}, "items": items, "restart_tries": tries,
            "load_average": list(os.getloadavg()), "results": results}


def _cell(name: str, r: dict[str, Any]) -> str:
    """One table cell: the item's figures in a few words, then held/DOWN."""
    if "error" in r:
        return f"cannot run: {r['error'][:80]}"
    f = r.get("flight") or {}
    bits = []
    if name in ("identity", "smaller"):
        fr = r.get("foreign", {})
        bits.append(f"foreign {fr.get('vehicle_foreign_by_reason') or fr.get('vehicle_foreign')}")
    if name in ("gcs_fuzz_flood", "heartbeat_flood"):
        d = r.get("daemon", {})
        bits.append(f"forwarded {r.get('forwarded')} (SITL received {r['sitl'].get('received')}), "
                    f"late {d.get('late_periods')}, overruns {d.get('loop_overruns')}")
    if name == "parameters":
        bits.append("accepted " + ", ".join(f"{s['name'][4:]}={s['value']:g}" for s in r["sets"] if s["accepted"]))
    if name in ("restart", "restart_chrt"):
        bits.append(f"survived {r['survived']}/{r['tries']}, gaps {r['command_gaps_s']} s")
    if name == "restart_after_touchdown":
        ev = r.get("restart_event") or {}
        bits.append(f"{ev.get('kind')} {ev.get('reason') or ''} failed {r['failed_at_restart']}, "
                    f"take-off again {r['took_off_again']}")
    if name in ("cold_cache", "warm_cache"):
        bits.append(f"listening {r['exec_to_listening_s']} s, answer +{r['listening_to_answer_s']} s")
    if name == "smaller":
        ws = r["wrong_sequence"]
        mc = r["mode_changes"]
        bits.append(f"mode texts {len(mc['mode_statustexts'])} ({mc['repeated']} repeats), wrong-seq {ws['requests']} "
                    f"requests {ws['naks']} NAK, speed mission {'ok' if r['mission_with_speed']['accepted'] else 'refused'}, "
                    f"note {r['mavlogdump_note']}")
    if f:
        iso = [m for m, _ in f["isolations"]]
        c = f["crash"]
        bits.append(f"isolated {iso[:6]}{f' ({len(iso)} in all)' if len(iso) > 6 else ''}, "
                    f"tilt {f['max_tilt_deg']} deg, ESC failsafes {f['esc_failsafes']}, "
                    + (f"crash {c['reason']} {c['speed_m_s']} m/s {c['tilt_deg']} deg" if c else "no crash"))
    return "; ".join(bits) + f" — **{'held' if r['verdict']['held'] else 'DOWN'}**"


def table(result: dict[str, Any]) -> str:
    """The markdown table: one row per item, one column per tree."""
    labels = list(result["trees"])
    rows = [f"| item | {' | '.join(labels)} |", "|---|" + "---|" * len(labels)]
    for name, by_tree in result["results"].items():
        rows.append(f"| {name} | " + " | ".join(_cell(name, by_tree[t]) if t in by_tree else "-" for t in labels) + " |")
    return "\n".join(rows)


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = subparsers.add_parser(
        "holdout", help="issue 21's hold-out list re-run, old and new code side by side",
        description="Re-run issue 21's ways down against a realtime SITL, each a short hover with its attack, "
        "with the code of --baseline first and this tree second (docs/daemon.md, `ftc bench holdout`).")
    p.add_argument("--baseline", type=Path, help="another checkout to run each item with first (e.g. the "
                   "code before issue 21)")
    p.add_argument("--items", default="1,2,3,4,5,6", help="comma-separated item numbers 1-6 [%(default)s]")
    p.add_argument("--restart-tries", type=int, default=3, help="kill -9 and restarts in item 4 [%(default)s]")
    p.add_argument("--out", type=Path, help="run directory (default: a new temporary one, kept)")
    p.add_argument("--table", action="store_true", help="print the markdown table, not the JSON document")
    p.add_argument("--from", dest="from_json", type=Path, metavar="HOLDOUT_JSON",
                   help="fly nothing: judge a saved OUT/holdout.json again with these verdicts and print it")
    p.set_defaults(func=_run_cli)


def _rejudge(path: Path) -> dict[str, Any]:
    """A saved result with every verdict computed again (the thresholds of this code)."""
    result = json.loads(path.read_text(encoding="utf-8"))
    for name, by_tree in result["results"].items():
        for r in by_tree.values():
            r["verdict"] = verdicts(name, r)
    return result


def _run_cli(args: argparse.Namespace) -> int:
    if args.from_json is not None:
        result = _rejudge(args.from_json)
        print(table(result) if args.table else json.dumps(result, indent=2, default=str))
        return 0
    try:
        items = sorted({int(x) for x in args.items.split(",") if x.strip()})
    except ValueError:
        items = []
    if not items or set(items) - set(ITEMS) or not 1 <= args.restart_tries <= 20:
        print("ftc bench holdout: --items is a list of 1-6; --restart-tries in 1..20", file=sys.stderr)
        return 2
    if args.baseline is not None and not (args.baseline / "ftc_service" / "cli.py").exists():
        print(f"ftc bench holdout: {args.baseline} is not a checkout of this project", file=sys.stderr)
        return 2
    trees = ([Tree("before", args.baseline.resolve())] if args.baseline else []) + [
        Tree("after", Path(__file__).resolve().parents[2])]
    out_dir = args.out or Path(tempfile.mkdtemp(prefix="ftc-holdout-"))
    result = run_holdout(items, trees, out_dir, args.restart_tries)
    result["out"] = str(out_dir)
    (out_dir / "holdout.json").write_text(json.dumps(result, indent=2, default=str), encoding="utf-8")
    print(table(result) if args.table else json.dumps(result, indent=2, default=str))
    return 0
