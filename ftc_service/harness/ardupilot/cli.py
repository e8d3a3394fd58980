"""``ftc ardupilot``: fly ArduCopter SITL on octo-ftc's plant, alone or with octo-ftc.

    ftc ardupilot compare [--cases singles,paper,doubles,first-two]
                          [--configs ardupilot,octo-observer,octo-rpm] [--seeds 1,2,3]
                          [--kill-daemon-after N] [--jobs 2] [--ardupilot-speedup X]
                          [--ardupilot PATH] [--resume] --out DIR

The ArduCopter SITL binary comes from ``--ardupilot`` or ``OCTO_FTC_ARDUPILOT_SITL``
(docs/ardupilot.md, "ArduPilot in the loop"); without one the command exits 2 saying so.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["register", "run"]


def _names(text: str, known: dict[str, object], what: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown {what} {bad or text!r}; known: {', '.join(known)}")
    return names


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    from ftc_service.harness.ardupilot.compare import CASES, CONFIGS

    parser = subparsers.add_parser(
        "ardupilot", help="fly ArduCopter SITL on octo-ftc's plant, alone or with octo-ftc switching its mixer",
        description="Fly ArduCopter SITL (a binary you built; OCTO_FTC_ARDUPILOT_SITL or --ardupilot) on the "
        "JSON physics, hover at --altitude, fail motors, and compare ArduPilot alone with ArduPilot plus octo-ftc "
        "from the plant's truth. Exit 0 when every flight ran, 1 if one could not be flown, 2 on bad usage.")
    sub = parser.add_subparsers(dest="ardupilot_command", metavar="ACTION", required=True)
    cmp = sub.add_parser("compare", help="fly cases x configurations side by side")
    cmp.add_argument("--cases", type=lambda t: _names(t, dict(CASES), "case"), default=["singles", "paper"],
                     help=f"comma-separated: {', '.join(CASES)} [singles,paper]")
    cmp.add_argument("--configs", type=lambda t: _names(t, dict(CONFIGS), "configuration"),
                     default=list(CONFIGS), help=f"comma-separated: {', '.join(CONFIGS)} [all]")
    cmp.add_argument("--seeds", default="1", help="comma-separated noise seeds [%(default)s]")
    cmp.add_argument("--scenario", default="paper-iros2015", help="airframe, noise and wind from this scenario "
                     "(its faults are not used) [%(default)s]")
    cmp.add_argument("--altitude", type=float, default=5.0, help="hover height (m) [%(default)s]")
    cmp.add_argument("--gap", type=float, default=8.0, help="seconds between failures [%(default)s]")
    cmp.add_argument("--kill-daemon-after", type=int, metavar="N",
                     help="kill -9 the daemon 1 s after the N-th failure (octo configurations)")
    cmp.add_argument("--jobs", type=int, default=1, help="flights at a time (one ArduPilot instance each) [%(default)s]")
    cmp.add_argument("--first-instance", type=int, default=1, metavar="I",
                     help="ArduPilot instance of the first job (ports + 10 I); another comparison running beside "
                     "this one needs its own [%(default)s]")
    cmp.add_argument("--ardupilot-speedup", type=float, default=1.0, metavar="X",
                     help="ArduPilot's --speedup for the flights without octo-ftc (lockstep keeps the physics "
                     "identical; the daemon's flights always run at 1) [%(default)s]")
    cmp.add_argument("--ardupilot", help="ArduCopter SITL binary [$OCTO_FTC_ARDUPILOT_SITL]")
    cmp.add_argument("--out", required=True, help="directory for the flights and results.jsonl")
    cmp.add_argument("--resume", action="store_true",
                     help="take the flights already flown in --out (same spec, not aborted) as done and fly the rest")
    cmp.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    cmp.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ftc_service.harness.ardupilot.compare import aggregate, by_case, compare, plan, table
    from ftc_service.harness.ardupilot.flight import FlightSpec
    from ftc_service.harness.ardupilot.launch import ArdupilotMissing, find_binary

    try:
        binary = find_binary(args.ardupilot)
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except (ArdupilotMissing, ValueError) as err:
        print(f"ftc ardupilot: {err}")
        return 2
    if (args.jobs < 1 or not 0.5 <= args.altitude <= 100 or args.gap <= 0 or not 0 <= args.first_instance <= 40
            or not 1.0 <= args.ardupilot_speedup <= 10.0):
        print("ftc ardupilot: --jobs must be at least 1, --altitude within 0.5-100 m, --gap positive, "
              "--first-instance within 0-40, --ardupilot-speedup within 1-10")
        return 2
    from mixers.resources import read_named_toml
    from sitl.errors import ScenarioError

    try:
        airframe = str(read_named_toml(args.scenario, "sitl", "scenarios", "scenario", ScenarioError)
                       .get("airframe", "coax_octo_paper"))
    except ScenarioError as err:
        print(f"ftc ardupilot: {err}")
        return 2
    base = FlightSpec(scenario=args.scenario, altitude_m=args.altitude, gap_s=args.gap, ardupilot=str(binary),
                      kill_daemon_after=args.kill_daemon_after, speedup=args.ardupilot_speedup)
    results = compare(plan(args.cases, args.configs, seeds, base, airframe), Path(args.out), jobs=args.jobs,
                      first_instance=args.first_instance, resume=args.resume)
    seeds_flown = len({r["spec"]["seed"] for r in results})
    text = table(results) + "\n\n" + aggregate(results) + ("\n\n" + by_case(results) if seeds_flown > 1 else "")
    print(json.dumps(results, indent=2) if args.json else text)
    return 1 if any(r["outcome"] == "aborted" for r in results) else 0
