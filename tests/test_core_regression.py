"""The core flies every shipped scenario to the isolations and latencies recorded before its split.

``tests/data/core_regression.json`` was written by the core as it was before the detector
and allocation strategy became parts (docs/architecture.md), with::

    python tests/test_core_regression.py --write      # all shipped scenarios, seeds 1-3

run on a checkout of that core (``PYTHONPATH=CHECKOUT``). It was re-recorded the same way
on main's pre-split core once main's flight controller changed (the guidance API moved
stuck-motor@1's isolation by one ESC sample, 12.10 -> 12.09 s); a change of behaviour
elsewhere that moves a row is re-recorded like that, on the code before the change.
The partial-loss rows were re-recorded on the code of the change itself (issue 22, partial
losses): a 50 % loss is now flown on with its estimated effectiveness (``fault_compensated``,
no isolation) where the loss fit's check shows less than half a whole loss (seeds 1 and 3),
and cut as before where it shows more (seed 2); every other row is unchanged.
The paper-no-esc rows and yaw-sacrificed@2 were re-recorded on the code of the partner
relief (issue 22, the whole arm): once motor 6 is cut its partner 5 is held at 0.6 of the
hover thrust, which unloads the opposite arm too, so motor 2's loss shows later (0.075-0.09
s instead of 0.05-0.06 s) and 4's and 8's as fast or sooner; every isolation, survival and
count is unchanged.

For each flight it holds what a refactoring must not change: every fault's isolated motor,
isolation time, latency, channel and verdict, whether the vehicle survived, the wrong
isolations and false alarms, the final failed set, and the vehicle time of every
``fault_isolated`` event (to the microsecond of events.jsonl). The suite flies the shipped
scenarios at their own seed (the ten-minute fault-free flight aside, whose rows other tests
cover); ``FTC_FULL_REGRESSION=1`` flies every row of the table (seeds 1-3, about 2,600 s of
simulated flight).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import pytest

DATA = Path(__file__).parent / "data" / "core_regression.json"
SEEDS = (1, 2, 3)
# flown by the default suite: every shipped scenario at its own seed but the 610 s fault-free one
QUICK_SKIP = {"fault-free-10min"}
FAULT_FIELDS = ("motor", "type", "injected_s", "isolated_motor", "isolated_s", "latency_s", "channel", "correct")


def scenario_names() -> list[str]:
    import sitl

    return sorted(p.stem for p in (Path(sitl.__file__).parent / "scenarios").glob("*.toml"))


def record(summary: dict[str, Any], events_path: Path) -> dict[str, Any]:
    """What the regression table keeps of one flight's summary.json and events.jsonl."""
    from ftc_service.control.events import read_events

    isolations = [[e["t_s"], e["motor"], e.get("source")] for e in read_events(events_path)
                  if e["kind"] == "fault_isolated"]
    return {
        "scenario": summary["scenario"], "seed": summary["seed"],
        "survived": summary["survived"], "crashed": summary["crashed"],
        "wrong_isolations": summary["wrong_isolations"], "false_alarms": summary["false_alarms"],
        "final_failed": summary["final_failed"],
        "faults": [{k: f[k] for k in FAULT_FIELDS} for f in summary["faults"]],
        "isolations": isolations,
    }


def fly(name: str, seed: int, out: Path) -> dict[str, Any]:
    from ftc_service.harness.simulate import run_simulation

    summary = run_simulation(name, out, seed=seed)
    return record(summary, out / "events.jsonl")


def table() -> dict[str, dict[str, Any]]:
    if not DATA.exists():  # being written (``--write``); the coverage test fails without it
        return {}
    return json.loads(DATA.read_text(encoding="utf-8"))["flights"]


def rows(full: bool) -> list[tuple[str, int]]:
    keys = sorted(table())
    out = []
    for key in keys:
        name, seed = key.rsplit("@", 1)
        if full or (int(seed) == 1 and name not in QUICK_SKIP):
            out.append((name, int(seed)))
    return out


FULL = os.environ.get("FTC_FULL_REGRESSION") == "1"


@pytest.mark.parametrize("name,seed", rows(FULL))
def test_the_core_reproduces_the_recorded_isolations_and_latencies(name, seed, tmp_path):
    expected = table()[f"{name}@{seed}"]
    assert fly(name, seed, tmp_path) == expected


def test_the_table_covers_every_shipped_scenario_at_seeds_1_to_3():
    assert sorted(table()) == sorted(f"{n}@{s}" for n in scenario_names() for s in SEEDS)


def _write(keep: Path | None) -> None:
    import tempfile

    flights = {}
    for name in scenario_names():
        for seed in SEEDS:
            with tempfile.TemporaryDirectory() as tmp:
                out = keep / f"{name}@{seed}" if keep is not None else Path(tmp)
                flights[f"{name}@{seed}"] = fly(name, seed, out)
            print(f"{name}@{seed}: {flights[f'{name}@{seed}']['faults']}", file=sys.stderr)
    doc = {"made_by": "python tests/test_core_regression.py --write", "flights": flights}
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit("usage: python tests/test_core_regression.py --write [--keep DIR]")
    keep_dir = Path(sys.argv[sys.argv.index("--keep") + 1]) if "--keep" in sys.argv else None
    _write(keep_dir)
