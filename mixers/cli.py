"""``ftc mixers build|show|list|export-ardupilot``: write and inspect the offline mixer table,
and export it as ArduPilot's Lua mixer (docs/ardupilot.md).

Exit codes: 0 success, 2 bad usage or input (unknown airframe, invalid motor list,
unreadable table or a table built for another airframe).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the commands import the solvers lazily, so that `ftc --help` is quick
    from mixers.airframe import Airframe
    from mixers.table import MixerTable

__all__ = ["register"]

_STATUSES = ("controllable", "yaw_sacrificed", "equilibrium_only", "uncontrollable")
_DEFAULT_AIRFRAME = "coax_octo_paper"


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    parser = subparsers.add_parser(
        "mixers", help="offline mixer table: build, show one fault set, list all",
        description="The offline mixer table of the paper (section III.B): for every set of "
        "failed motors, the minimum-energy hover thrusts, the control authority and the "
        "runtime law.",
    )
    sub = parser.add_subparsers(dest="mixers_command", metavar="ACTION", required=True)

    def common(p: argparse.ArgumentParser, table: bool = True) -> None:
        p.add_argument("--airframe", default=_DEFAULT_AIRFRAME, metavar="NAME|FILE",
                       help=f"shipped airframe name or path to a TOML file (default {_DEFAULT_AIRFRAME})")
        if table:
            p.add_argument("--table", metavar="FILE", default=None,
                           help="table file written by `ftc mixers build` (default: the shipped "
                           "table of the airframe, or one built in memory)")
        p.add_argument("--json", action="store_true", help="print one JSON document on stdout")

    b = sub.add_parser("build", help="build the table and write it as JSON",
                       description="Solve every fault set and write the table as JSON "
                       "(deterministic bytes).")
    common(b, table=False)
    b.add_argument("--out", metavar="FILE", default=None,
                   help="output file (default ./<airframe name>.json; '-' for stdout)")
    b.add_argument("--max-failed", type=int, default=None, metavar="N",
                   help="largest number of failed motors, 0 to n-1 for an airframe of n rotors "
                   "(default n-1: all 2^n - 1 sets, as shipped; the octorotor's 255, 163 with 4)")
    b.set_defaults(func=_cmd_build)

    s = sub.add_parser("show", help="one fault set: status, hover thrusts, authority",
                       description="Show one fault set; for sets the paper covers (directly or "
                       "by symmetry) the paper's entry is printed beside ours.")
    s.add_argument("motors", metavar="MOTORS",
                   help="failed motors, comma separated, e.g. 1,3,5 ('none' for no failure)")
    common(s)
    s.set_defaults(func=_cmd_show)

    lst = sub.add_parser("list", help="all fault sets, one a line, with counts per status",
                         description="List the fault sets of the table, one a line, and the "
                         "number of sets of each status at the end.")
    lst.add_argument("--status", choices=_STATUSES, default=None,
                     help="list only the sets of this status")
    common(lst)
    lst.set_defaults(func=_cmd_list)

    x = sub.add_parser("export-ardupilot", help="write the ArduPilot Lua mixer script and its parameters",
                       description="Write the Lua mixer octo-ftc switches on ArduPilot (FRAME_CLASS 17): "
                       "the factor tables of nominal and of every set ArduPilot can fly, and the "
                       "request protocol over SCR_USER1 (docs/ardupilot.md). Prints the parameters "
                       "it needs; the output is the same bytes on every run.")
    x.add_argument("--airframe", default=_DEFAULT_AIRFRAME, metavar="NAME|FILE",
                   help=f"shipped airframe name or path to a TOML file (default {_DEFAULT_AIRFRAME})")
    x.add_argument("--out", metavar="FILE", default="ftc_mixer.lua",
                   help="script file to write (default ./ftc_mixer.lua; '-' for stdout)")
    x.add_argument("--params", metavar="FILE", default=None,
                   help="also write the parameters as a .parm file (NAME value lines)")
    x.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    x.set_defaults(func=_cmd_export_ardupilot)


def _fail(msg: str) -> int:
    print(f"ftc mixers: {msg}", file=sys.stderr)
    return 2


def _airframe_and_table(args: argparse.Namespace) -> tuple[Airframe, MixerTable]:
    from mixers.airframe import load_airframe
    from mixers.table import default_table, load_table

    af = load_airframe(args.airframe)
    table = load_table(args.table, af) if args.table else default_table(af)
    return af, table


def _fmt_ratios(r: Iterable[float] | None) -> str:
    return " ".join(f"{x:5.2f}" for x in r) if r is not None else "none (hover infeasible)"


def _cmd_build(args: argparse.Namespace) -> int:
    import time

    from mixers.airframe import load_airframe
    from mixers.errors import MixersError
    from mixers.table import build_table

    try:
        af = load_airframe(args.airframe)
        if args.max_failed is not None and not 0 <= args.max_failed <= af.n_motors - 1:
            return _fail(f"--max-failed must be 0-{af.n_motors - 1} for airframe {af.name} "
                         f"({af.n_motors} rotors), got {args.max_failed}")
        t0 = time.perf_counter()
        table = build_table(af, args.max_failed)
        elapsed = time.perf_counter() - t0
    except MixersError as err:
        return _fail(str(err))
    out = args.out or f"{af.name}.json"
    if out == "-":
        sys.stdout.write(table.to_json())
        return 0
    try:
        table.save(out)
    except OSError as err:
        return _fail(f"cannot write {out}: {err.strerror}")
    counts = table.counts()
    if args.json:
        print(json.dumps({"out": out, "airframe": af.name, "fault_sets": len(table),
                          "counts": counts, "build_time_s": round(elapsed, 3)}))
    else:
        parts = ", ".join(f"{k} {v}" for k, v in counts.items())
        print(f"wrote {out}: {len(table)} fault sets of {af.name} ({parts}) in {elapsed:.2f} s")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from mixers.allocators import entry_for
    from mixers.errors import MixersError
    from mixers.faultset import parse_fault_set
    from mixers.paper import is_paper_layout, paper_ratios

    try:
        af, table = _airframe_and_table(args)
        failed = parse_fault_set(args.motors, af.n_motors)
        in_table = failed in table
        entry = entry_for(af, failed, table)
    except MixersError as err:
        return _fail(str(err))
    if args.json:
        print(json.dumps(entry.summary()))
        return 0
    name = ",".join(map(str, entry.failed)) or "none"
    lines = [f"failed motors: {name}   (airframe {af.name}"
             + ("" if in_table else "; not in the table, computed now") + ")",
             f"status: {entry.status}",
             f"authority (ACAI, N of rotor thrust): {entry.acai:.4g} (4-DOF), "
             f"{entry.acai_3dof:.4g} (thrust, roll, pitch)",
             "hover thrust / F (F = %.4g N):" % af.hover_thrust_n,
             "  motor  " + " ".join(f"{k:5d}" for k in range(1, af.n_motors + 1)),
             "  ours   " + _fmt_ratios(entry.hover_thrust_ratio)]
    ratios, how = paper_ratios(af, failed)
    if not is_paper_layout(af):
        pass  # the paper's tables are for its octorotor only
    elif how is None:
        lines.append("  paper  no entry")
    elif ratios is None:
        lines.append(f"  paper  no solution   [{how}]")
    else:
        lines.append("  paper  " + _fmt_ratios(ratios) + f"   [{how}]")
    if entry.law is not None and entry.status == "yaw_sacrificed":
        lines.append("  law    " + _fmt_ratios(entry.law.u0_n / af.hover_thrust_n)
                     + f"   [thrust, roll, pitch held; yaw torque {entry.law.v0[3]:.3g} N m]")
    print("\n".join(lines))
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from mixers.errors import MixersError

    try:
        _, table = _airframe_and_table(args)
    except MixersError as err:
        return _fail(str(err))
    entries = [e for e in table if args.status is None or e.status == args.status]
    if args.json:
        print(json.dumps([e.summary() for e in entries]))
        return 0
    for e in entries:
        name = ",".join(map(str, e.failed)) or "none"
        print(f"{name:<9} {e.status:<17} acai {e.acai:8.3f}   hover/F {_fmt_ratios(e.hover_thrust_ratio)}")
    counts = table.counts()
    print(f"{len(table)} fault sets: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def _cmd_export_ardupilot(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mixers.airframe import load_airframe
    from mixers.ardupilot.factors import export_factors
    from mixers.ardupilot.lua import parm_text, render_script, required_params
    from mixers.errors import MixersError

    try:
        export = export_factors(load_airframe(args.airframe))
    except MixersError as err:
        return _fail(str(err))
    script = render_script(export)
    if args.out == "-":
        sys.stdout.write(script)
    else:
        try:
            Path(args.out).write_text(script, encoding="utf-8")
            if args.params:
                Path(args.params).write_text(parm_text(export), encoding="utf-8")
        except OSError as err:
            return _fail(f"cannot write {err.filename}: {err.strerror}")
    params = required_params(export)
    out = sys.stderr if args.out == "-" else sys.stdout
    if args.json:
        print(json.dumps({"out": args.out, "params_file": args.params, "airframe": export.airframe_name,
                          "hash": export.sha256, "ftc_hash": export.hash24,
                          "sets": [s.mask for s in export.sets], "params": params}), file=out)
        return 0
    yaw_free = sum(1 for s in export.sets if not s.yaw_held)
    print(f"wrote {args.out}: {len(export.sets)} sets of {export.airframe_name} (nominal, "
          f"{len(export.sets) - 1 - yaw_free} controllable, {yaw_free} yaw_sacrificed), "
          f"table hash {export.sha256[:12]}, FTC_HASH {export.hash24}", file=out)
    print("set these ArduPilot parameters (reboot after FRAME_CLASS), install the script as "
          "APM/scripts/ftc_mixer.lua:", file=out)
    for name, value in params.items():
        print(f"  {name} {value:g}", file=out)
    print("  (SCR_HEAP_SIZE: the default of SITL and of boards with 1 MB of RAM, 200 KB, holds "
          "the script; see docs/ardupilot.md, \"Memory\", for smaller boards)", file=out)
    return 0
