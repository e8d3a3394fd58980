"""``ftc bench reconfigure``: the control step while switching into each of the 255 fault sets.

One :class:`~ftc_service.control.core.FlightCore` per fault set of 1..n failed motors (n the
airframe's motor count; on the octorotor the 254 of the table's 255 with a failure, and all eight), each flown in process at 1 m with
consistent telemetry: ``warmup`` healthy periods (ESC samples, at the modelled rotor
speeds, from the time the rotors have spun up: the last ``_ESC_LEAD`` of them), then ESC
samples with the set's motors at 0 rpm (up to three at once; of a larger set one after the
other, each once the previous one is isolated, since the ESC channel takes a slow-down
common to most rotors for timing) until the ESC channel has isolated the whole set (the
switch into it), then ``after`` periods in the new mode (full, yaw_sacrificed or emergency: best effort and a
landing). Every step is timed by the thread's CPU time (``time.thread_time_ns``: this
VM's wall clock stalls on its own) with the wall time (``perf_counter_ns``) beside.

All cores are built before the first flight and ``sys.modules`` is compared before and
after the flights: ``modules_imported_in_flight`` must be empty (no import inside a
control period). Like ``ftc run``, the start-up heap is collected and frozen first. The
cyclic collector is paused while a flight is timed and runs between flights: what is timed
is the step's own work (a full collection over the 255 flights' heap took 4-5 ms of one
step, deterministically, where the daemon flies one core).
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import numpy as np

__all__ = ["SwitchFlights", "fly_switches", "register", "report"]

_ESC_LEAD = 10


@dataclass
class SwitchFlights:
    """Step times (ns) of the flights of :func:`fly_switches`."""

    sets: list[tuple[int, ...]] = field(default_factory=list)
    cpu_ns: list[int] = field(default_factory=list)          # every step
    wall_ns: list[int] = field(default_factory=list)
    switch_cpu_ns: list[int] = field(default_factory=list)   # the step that switched, per set
    switch_wall_ns: list[int] = field(default_factory=list)
    control_modes: list[str] = field(default_factory=list)   # after the switch, per set
    unswitched: list[tuple[int, ...]] = field(default_factory=list)
    imported: list[str] = field(default_factory=list)
    build_s: float = 0.0


def _stages(failed: tuple[int, ...]) -> list[tuple[int, ...]]:
    """The order the motors of a set fail in: all at once for up to three (fewer than
    half the rotors), else one after the other (the ESC channel takes a slow-down common
    to most rotors for timing, not for failures)."""
    if len(failed) <= 3:
        return [failed]
    return [(m,) for m in failed]


def _stats_us(ns: list[int]) -> dict[str, float]:
    a = np.asarray(ns, dtype=float) / 1000.0
    return {"median_us": round(float(np.median(a)), 1), "p99_us": round(float(np.percentile(a, 99)), 1),
            "max_us": round(float(a.max()), 1), "n": int(a.size)}


def _fly_one(core: Any, failed: tuple[int, ...], out: SwitchFlights, warmup: int, after: int,
             period_s: float) -> None:
    """Fly ``core`` until it has switched to ``failed`` (and ``after`` more periods), or its step
    limit; the step times, and the switch's, go to ``out``."""
    from ftc_service.control.isolation import RPM_TO_RAD_S
    from ftc_service.control.telemetry import AttitudeSample, EscSample, PositionSample

    pos = np.array([0.0, 0.0, -1.0])
    still = np.zeros(3)
    ground = np.zeros(3)
    to_rpm = 1.0 / RPM_TO_RAD_S
    cpu, wall = time.thread_time_ns, time.perf_counter_ns
    stages = _stages(failed)
    dead: list[int] = []      # motors (0-based) at 0 rpm so far
    switched = False
    k = 0
    limit = warmup + len(stages) * (4 * core.config.esc.samples + 8) + after
    done_at = None
    while k < limit and (done_at is None or k < done_at + after):
        t_s = k * period_s
        if k >= warmup and stages and {m + 1 for m in dead} <= set(core.failed):
            dead += [m - 1 for m in stages.pop(0)]  # the next stage, once the last is isolated
        rpm = core.actuators.omega_rad_s * to_rpm
        if dead:
            rpm = rpm.copy()
            rpm[dead] = 0.0
        c0, w0 = cpu(), wall()
        # the first sample on the ground is the take-off point; then at 1 m, above the
        # armed altitude, so the observer channel runs too
        core.on_position(PositionSample(t_s, pos if k else ground, still))
        if k >= warmup - _ESC_LEAD:
            core.on_esc(EscSample(t_s, rpm))
        core.on_attitude(AttitudeSample(t_s, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        step = core.step(t_s)
        dc, dw = cpu() - c0, wall() - w0
        out.cpu_ns.append(dc)
        out.wall_ns.append(dw)
        if not switched and step.failed == failed:
            switched = True
            done_at = k
            out.switch_cpu_ns.append(dc)
            out.switch_wall_ns.append(dw)
            out.control_modes.append(step.control_mode)
        k += 1
    if not switched:
        out.unswitched.append(failed)


def fly_switches(airframe_name: str = "coax_octo_paper", warmup: int = 100, after: int = 20,
                 period_s: float = 0.005) -> SwitchFlights:
    """Fly one core per fault set through its switch; see the module docstring."""
    from mixers.airframe import load_airframe
    from mixers.table import default_table

    from ftc_service.control.core import CoreConfig, FlightCore, FlightPlan

    t0 = time.perf_counter()
    af = load_airframe(airframe_name)
    table = default_table(af)
    cfg = CoreConfig(control_period_s=period_s)
    plan = FlightPlan(takeoff_s=0.0, altitude_m=1.0, land_s=1e6)
    n = af.n_motors
    sets = [c for k in range(1, n + 1) for c in combinations(range(1, n + 1), k)]
    cores = [FlightCore(af, table, cfg, plan) for _ in sets]
    out = SwitchFlights(sets=sets, build_s=time.perf_counter() - t0)
    gc.collect()
    gc.freeze()
    before = set(sys.modules)
    gc_was_enabled = gc.isenabled()
    for failed, core in zip(sets, cores):
        gc.collect()
        gc.disable()
        _fly_one(core, failed, out, warmup, after, period_s)
        if gc_was_enabled:
            gc.enable()
    out.imported = sorted(set(sys.modules) - before)
    gc.unfreeze()
    return out


def report(flights: SwitchFlights) -> dict[str, Any]:
    """The JSON document of ``ftc bench reconfigure``."""
    modes: dict[str, int] = {}
    for m in flights.control_modes:
        modes[m] = modes.get(m, 0) + 1
    return {
        "fault_sets": len(flights.sets),
        "switched": len(flights.sets) - len(flights.unswitched),
        "unswitched": [",".join(map(str, s)) for s in flights.unswitched],
        "control_modes_after_switch": modes,
        "switch_step_cpu": _stats_us(flights.switch_cpu_ns) if flights.switch_cpu_ns else None,
        "switch_step_wall": _stats_us(flights.switch_wall_ns) if flights.switch_wall_ns else None,
        "all_steps_cpu": _stats_us(flights.cpu_ns),
        "all_steps_wall": _stats_us(flights.wall_ns),
        "modules_imported_in_flight": flights.imported,
        "build_s": round(flights.build_s, 3),
        "clock": "cpu: time.thread_time_ns of the step; wall: time.perf_counter_ns",
        "gc": "the cyclic collector paused during each timed flight, run between flights",
    }


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = subparsers.add_parser(
        "reconfigure", help="control step time while switching into each of the 255 fault sets",
        description="Fly one in-process core per fault set (1..n failed motors of the airframe's n) at 1 m and switch "
        "it into that set through the ESC channel; median, p99 and max of the step's thread CPU "
        "time (and wall time), over the switching steps and over all steps, and the modules "
        "imported during the flights. JSON on stdout.")
    p.add_argument("--airframe", default="coax_octo_paper", metavar="NAME|FILE",
                   help="airframe (default coax_octo_paper)")
    p.add_argument("--warmup", type=int, default=100, metavar="N",
                   help=f"healthy periods before the failure (default 100, at least {_ESC_LEAD + 1})")
    p.add_argument("--after", type=int, default=20, metavar="N",
                   help="periods flown after the switch (default 20)")
    p.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    from mixers.errors import MixersError

    if args.warmup <= _ESC_LEAD or args.after < 0:
        print(f"ftc bench reconfigure: --warmup must be > {_ESC_LEAD} and --after >= 0", file=sys.stderr)
        return 2
    print("ftc bench reconfigure: flying 255 switches ...", file=sys.stderr, flush=True)
    try:
        flights = fly_switches(args.airframe, args.warmup, args.after)
    except MixersError as err:
        print(f"ftc bench reconfigure: {err}", file=sys.stderr)
        return 2
    print(json.dumps(report(flights), indent=1))
    return 0
