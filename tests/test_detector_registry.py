"""The detector registry is the one list of detectors: the docs, the config, campaign
specs, ``ftc simulate`` and the ground-station table take it, and a new detector needs
only its module and an entry (ftc_service/control/detectors/registry.py)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from ftc_service.control.core import CoreConfig
from ftc_service.control.detectors import registry
from ftc_service.control.detectors.base import Detector

ROOT = Path(__file__).resolve().parents[1]


def _parts_table_names() -> list[str]:
    """The first column of docs/core.md's table under "## Parts"."""
    text = (ROOT / "docs" / "core.md").read_text()
    section = text[text.index("\n## Parts"):]
    section = section[:section.index("\n## ", 1)]
    return re.findall(r"^\| `([a-z0-9_]+)` \|", section, flags=re.M)


def test_the_docs_list_the_registry_s_detectors_in_its_order() -> None:
    assert _parts_table_names() == list(registry.names())
    cli_row = next(line for line in (ROOT / "docs" / "core.md").read_text().splitlines()
                   if line.startswith("| `--detector NAME`"))
    assert re.findall(r"`([a-z0-9_]+)`", cli_row.split("|")[3]) == list(registry.names())


def test_each_entry_s_settings_are_its_section_of_the_core_config_and_its_parameters_fit_mavlink() -> None:
    fields = CoreConfig.model_fields
    for e in registry.entries():
        if e.settings is not None:
            assert fields[e.settings.key].annotation is e.settings.model
            assert getattr(CoreConfig(), e.settings.key) == e.settings.model()
    params = [p.name for e in registry.entries() for p in e.gcs_params]
    assert len(params) == len(set(params)) and all(len(p) <= 16 for p in params)
    assert registry.names(daemon=True) == ("octo", "px4", "ardupilot", "none")


def test_an_unknown_or_taken_name_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown detector 'magic'; choose one of octo, px4"):
        registry.entry("magic")
    with pytest.raises(ValueError, match="registered already"):
        registry.register(registry.entry("octo"))


def test_the_core_sees_only_the_interface_s_members() -> None:
    # every shipped detector derives from the protocol, so the optional capabilities
    # have their defaults; the core module names no detector implementation
    from ftc_service.control.detectors.simple import NoDetector

    det = NoDetector()
    assert isinstance(det, Detector) and det.excitation(1.0) is None and det.tunable("isolation") is None
    with pytest.raises(KeyError):
        det.retune("isolation", CoreConfig().isolation)
    source = (ROOT / "ftc_service" / "control" / "core.py").read_text()
    assert not re.search(r"detectors\.(octo|px4|ardupilot|simple)|getattr\(self\.detector|isinstance\(", source)


# The toy detector: its module is all a new detector needs, with its entry registered.
# It isolates motor `motor` once the motors have been on for `after_s`.
TOY_MODULE = '''
from pydantic import BaseModel, ConfigDict, Field

from ftc_service.control.detectors import registry
from ftc_service.control.detectors.base import Channel, Verdict, VerdictKind
from ftc_service.control.detectors.simple import NoDetector


class ToyConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    motor: int = Field(3, ge=1, le=8)
    after_s: float = Field(1.0, ge=0)


class ToyDetector(NoDetector):
    name = "toy"

    def __init__(self, config):
        super().__init__()
        self.config = config
        self._on_since = None
        self._done = False

    def step(self, inp):
        if not inp.motors_on or self._done:
            return []
        self._on_since = inp.t_s if self._on_since is None else self._on_since
        if inp.t_s - self._on_since < self.config.after_s:
            return []
        self._done = True
        return [Verdict(VerdictKind.ISOLATED, Channel.ESC, (self.config.motor,))]

    def tunable(self, section):
        return self.config if section == "toy" else None

    def retune(self, section, settings):
        self.config = settings


def build(ctx):
    from ftc_service.control.allocation import TableAllocation

    return ToyDetector(ctx.settings), TableAllocation(ctx.airframe, ctx.laws, ctx.actuators.partner_of)


ENTRY = registry.DetectorEntry(
    "toy", "isolates one motor after a while; the offline table's laws", build,
    registry.SettingsSection("toy", ToyConfig, "the toy detector's motor and delay"),
    (registry.GcsParam("FTC_TOY_AFTER", "toy", "after_s", "toy: isolate after (s)", limits=(0.0, 10.0),
                       why="a toy's delay"),))
'''

# Run in a fresh interpreter: the entry is registered before the core is imported, as
# an entry in registry.py would be.
TOY_SCRIPT = '''
import json, sys
import numpy as np
from ftc_service.control.detectors import registry
import toy_detector
registry.register(toy_detector.ENTRY)

from mixers.airframe import load_airframe
from mixers.table import default_table
from ftc_service.cli import build_parser
from ftc_service.control.core import FlightCore, FlightPlan
from ftc_service.control.parts import build_parts
from ftc_service.control.telemetry import AttitudeSample, PositionSample
from ftc_service.gcs.setup import detector_params
from ftc_service.offline.campaign_spec import parse_spec
from ftc_service.runtime.config import load_settings

settings = load_settings(sys.argv[1])
args = build_parser(["simulate"]).parse_args(["simulate", "--scenario", "x", "--detector", "toy"])
spec = parse_spec({"name": "x", "detectors": ["octo", "toy"]})
af = load_airframe("coax_octo_paper")
table = default_table(af)
core = FlightCore(af, table, settings.core, FlightPlan(takeoff_s=0.0, altitude_m=1.0, land_s=60.0),
                  parts=build_parts(settings.detector, af, table, settings.core))
params = {p.name: p for p in detector_params(core)}
params["FTC_TOY_AFTER"].set(0.5)
zero = np.zeros(3)
events = []
for k in range(200):
    t = 0.005 * k
    core.on_attitude(AttitudeSample(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    core.on_position(PositionSample(t, zero, zero))
    out = core.step(t)
    events += [(round(e.t_s, 3), e.kind) for e in out.events]
print(json.dumps({"detector": settings.detector, "motor": settings.core.toy.motor, "cli": args.detector,
                  "campaign": list(spec.detectors), "params": sorted(params),
                  "after_s": core.detector.config.after_s, "failed": list(core.failed), "events": events}))
'''


def test_a_toy_detector_needs_only_its_module_and_its_registry_entry(tmp_path: Path) -> None:
    (tmp_path / "toy_detector.py").write_text(TOY_MODULE)
    (tmp_path / "ftc.toml").write_text('detector = "toy"\n[core.toy]\nmotor = 6\n')
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(tmp_path)])}
    env.pop("FTC_DETECTOR", None)
    run = subprocess.run([sys.executable, "-c", textwrap.dedent(TOY_SCRIPT), str(tmp_path / "ftc.toml")],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout.splitlines()[-1])
    assert got["detector"] == got["cli"] == "toy" and got["motor"] == 6   # the config takes it, and [core.toy]
    assert got["campaign"] == ["octo", "toy"]                               # a campaign spec
    assert got["params"] == ["FTC_TOY_AFTER"] and got["after_s"] == 0.5     # the GCS table retunes it
    assert got["failed"] == [6]                                             # it flies: the core switched
    kinds = [k for _, k in got["events"]]
    assert "fault_isolated" in kinds and kinds.index("fault_isolated") > kinds.index("mode_changed")
    assert "toy" not in registry.names()   # this process never saw it
