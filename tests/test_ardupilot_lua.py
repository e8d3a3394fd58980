"""The generated ArduPilot Lua mixer under a real Lua 5.3 (lupa), against a stand-in of the
bindings it calls (tests/data/ardupilot_bindings_standin.lua), and its export command."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from decimal import Decimal
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.ardupilot.curve import PINNED_PARAMS
from mixers.ardupilot.factors import FactorExport, ardupilot_mask, export_factors
from mixers.ardupilot.lua import (
    HEARTBEAT_MS, PERIOD_MS, REPEAT_FOR_MS, REPEAT_MS, MixerMessage, parm_text, parse_statustext,
    render_script, required_params,
)
from mixers.table import TableStatus, default_table

lua53 = pytest.importorskip("lupa.lua53")

STANDIN = Path(__file__).resolve().parent / "data" / "ardupilot_bindings_standin.lua"
VM_I_COUNT = 10000      # SCR_VM_I_COUNT default: instructions one run of a script may take
HEAP_BYTES = 200 * 1024  # SCR_HEAP_SIZE default on SITL / Linux / boards of 1 MB and more

# Runs f and counts the VM instructions it executes; with script_only, only those of the
# script's own functions (ArduPilot's bindings are C and do not count against the limit).
_COUNTED = """
return function(f, script_only)
  local n = 0
  local function count()
    if not script_only then
      n = n + 1
    elseif debug.getinfo(2, 'S').source == '=ftc_mixer.lua' then
      n = n + 1
    end
  end
  debug.sethook(count, '', 1)
  local r = table.pack(pcall(f))
  debug.sethook()
  return n, table.unpack(r, 1, r.n)
end
"""


class Autopilot:
    """ArduPilot's scripting engine in miniature: runs the script's chunk once, then its
    returned function every returned delay (lua_scripts: next run = start + delay), on a
    manual clock; counts the VM instructions of every run."""

    def __init__(self, script: str, stored_request: float = 0.0, frame_class: int = 17,
                 script_only: bool = False) -> None:
        self.script_only = script_only
        self.lua = lua53.LuaRuntime(unpack_returned_tuples=True)
        self.lua.execute(STANDIN.read_text(encoding="utf-8"))
        self.s = self.lua.globals().STANDIN
        self.s.frame_class = frame_class
        self.s.params["SCR_USER1"] = self.f32(stored_request)
        self._counted = self.lua.execute(_COUNTED)
        self.lua.execute("collectgarbage('collect')")
        kb0 = self.lua.eval("collectgarbage('count')")
        chunk = self.lua.eval("function(src) return assert(load(src, '=ftc_mixer.lua')) end")(script)
        self.max_instructions = 0
        ret = self._run(chunk)
        self.fn, self.period_ms = (ret + (None, None))[:2]
        self.lua.execute("collectgarbage('collect')")
        self.heap_bytes = (self.lua.eval("collectgarbage('count')") - kb0) * 1024

    def f32(self, x: float) -> float:
        return float(self.lua.globals().STANDIN_F32(float(x)))

    def _run(self, fn: Any) -> tuple[Any, ...]:
        n, ok, *ret = self._counted(fn, self.script_only)
        assert ok, ret
        self.max_instructions = max(self.max_instructions, n)
        return tuple(ret)

    def run_ms(self, duration_ms: int) -> None:
        end = self.s.now_ms + duration_ms
        while self.fn is not None and self.s.now_ms + self.period_ms <= end:
            self.s.now_ms = self.s.now_ms + self.period_ms
            self.fn, self.period_ms = self._run(self.fn)
        self.s.now_ms = end

    def param_set(self, value: float) -> None:
        """A ground station's PARAM_SET of SCR_USER1 (an AP_Float)."""
        self.s.params["SCR_USER1"] = self.f32(value) if math.isfinite(value) else value

    def texts(self) -> list[str]:
        return [t.text for t in self.s.texts.values()]

    def named(self, name: str) -> list[float]:
        return [n.value for n in self.s.named.values() if n.name == name]

    def calls(self) -> list[str]:
        return list(self.s.calls.values())

    def load_count(self) -> int:
        return len(self.s.loads)

    def loaded(self, index: int = -1) -> np.ndarray:
        """The factor table of a load_factors call, (12, 4): columns roll, pitch, yaw, throttle."""
        loads = list(self.s.loads.values())
        t = loads[index]
        return np.array([[t[c][i] for c in ("roll", "pitch", "yaw", "throttle")] for i in range(12)])


@pytest.fixture(scope="module")
def export() -> FactorExport:
    return export_factors(load_airframe("coax_octo_paper"))


@pytest.fixture(scope="module")
def script(export: FactorExport) -> str:
    return render_script(export)


def _as_loaded(export: FactorExport, mask: int) -> np.ndarray:
    """The exported factors of a set as ArduPilot holds them: 12 float32 slots."""
    out = np.zeros((12, 4))
    out[:8] = export.by_mask()[mask].factors
    return out.astype(np.float32).astype(float)


def test_boot_follows_the_forced_order_and_loads_nominal(export: FactorExport, script: str) -> None:
    ap = Autopilot(script)
    assert ap.calls() == ["add_motor"] * 8 + ["load_factors", "init"]
    assert ap.s.initialised and ap.s.mav_type == "OCTOROTOR"
    assert [ap.s.test_order[i] for i in range(8)] == list(export.testing_order)
    assert np.array_equal(ap.loaded(), _as_loaded(export, 0))
    assert ap.texts() == ["FTC mixer script ready, nominal"]
    assert ap.named("FTC_MIX") == [0.0] and ap.named("FTC_HASH") == [float(export.hash24)]
    assert ap.period_ms == PERIOD_MS <= 5
    assert list(ap.s.refused.values()) == []


def test_boot_rule_resets_a_stored_request(export: FactorExport, script: str) -> None:
    ap = Autopilot(script, stored_request=0x10)  # a request saved before a reboot
    ap.run_ms(50)
    assert ap.s.params["SCR_USER1"] == 0.0 and ap.s.saved["SCR_USER1"] == 0.0
    assert ap.load_count() == 1 and np.array_equal(ap.loaded(), _as_loaded(export, 0))
    assert ap.named("FTC_MIX") == [0.0]


def test_a_request_loads_its_set_and_is_confirmed_within_one_period(export: FactorExport, script: str) -> None:
    ap = Autopilot(script)
    ap.run_ms(12)
    mask = ardupilot_mask([6], load_airframe("coax_octo_paper"))
    ap.param_set(mask)
    t_request = ap.s.now_ms
    ap.run_ms(PERIOD_MS)
    assert np.array_equal(ap.loaded(), _as_loaded(export, mask))
    assert ap.named("FTC_MIX")[-1] == mask
    assert ap.texts()[-1] == "FTC mixer 0x10 loaded: motors 5 off"
    confirm = [n for n in ap.s.named.values() if n.name == "FTC_MIX"][-1]
    assert confirm.t_ms - t_request <= PERIOD_MS
    assert parse_statustext(ap.texts()[-1]) == MixerMessage("loaded", 0x10, 0x10)
    ap.run_ms(100)  # the same value is not loaded again
    assert ap.load_count() == 2


def test_every_exported_set_loads_exactly(export: FactorExport, script: str) -> None:
    ap = Autopilot(script)
    for s in export.sets[1:] + export.sets[:1]:
        ap.param_set(s.mask)
        ap.run_ms(PERIOD_MS)
        assert np.array_equal(ap.loaded(), _as_loaded(export, s.mask)), s.mask
        assert ap.named("FTC_MIX")[-1] == s.mask
    assert ap.load_count() == len(export.sets) + 1
    assert ap.max_instructions < VM_I_COUNT


def _unknown_masks() -> list[int]:
    airframe = load_airframe("coax_octo_paper")
    table = default_table(airframe)
    return [ardupilot_mask(e.failed, airframe) for e in table
            if e.status in (TableStatus.EQUILIBRIUM_ONLY, TableStatus.UNCONTROLLABLE)]


@pytest.mark.parametrize("value, shown", [
    (float(_unknown_masks()[0]), f"0x{_unknown_masks()[0]:02X}"),   # equilibrium_only / uncontrollable
    (255.0, "0xFF"), (-1.0, "-1"), (256.0, "256"), (2.5, "0x??"), (1e9, "0x??"),
    (float("nan"), "0x??"), (float("inf"), "0x??"), (-float("inf"), "0x??"),
])
def test_unknown_set_and_garbage_are_refused_and_the_last_good_set_kept(
        export: FactorExport, script: str, value: float, shown: str) -> None:
    ap = Autopilot(script)
    ap.param_set(0x01)
    ap.run_ms(PERIOD_MS)
    loads = ap.load_count()
    ap.param_set(value)
    ap.run_ms(PERIOD_MS)
    assert ap.texts()[-1] == f"FTC mixer {shown} refused (unknown set), keeping 0x01"
    assert parse_statustext(ap.texts()[-1]) == MixerMessage(
        "refused", int(shown, 16) if shown.startswith("0x") and shown != "0x??" else None, 0x01, shown)
    assert ap.named("FTC_MIX")[-1] == 0x01
    assert ap.load_count() == loads and np.array_equal(ap.loaded(), _as_loaded(export, 0x01))
    texts = len(ap.texts())
    ap.run_ms(200)  # a refused value still set is not refused again every poll
    assert len(ap.texts()) == texts
    ap.param_set(0x00)  # and a good request afterwards still works
    ap.run_ms(PERIOD_MS)
    assert ap.texts()[-1] == "FTC mixer 0x00 loaded: nominal"
    assert np.array_equal(ap.loaded(), _as_loaded(export, 0))


def test_unknown_masks_are_exactly_the_unexported_ones(export: FactorExport) -> None:
    # the table holds the 255 sets with a motor left; 0xFF (all off) is refused as well
    assert set(_unknown_masks()) | {s.mask for s in export.sets} == set(range(255))
    assert not set(_unknown_masks()) & {s.mask for s in export.sets}


def test_heartbeat_sends_the_loaded_mask_and_the_hash_at_1_hz(export: FactorExport, script: str) -> None:
    ap = Autopilot(script)
    ap.param_set(0x50)
    ap.run_ms(3000)
    assert ap.named("FTC_HASH") == [float(export.hash24)] * 4          # boot + 3 s
    beats = [n.t_ms for n in ap.s.named.values() if n.name == "FTC_HASH"]
    assert np.diff(beats).tolist() == [HEARTBEAT_MS] * 3
    mixes = [(n.t_ms, n.value) for n in ap.s.named.values() if n.name == "FTC_MIX"]
    assert mixes[0] == (0, 0.0) and {v for _, v in mixes[1:]} == {80.0}
    # the confirmation, then a repeat every REPEAT_MS for REPEAT_FOR_MS, then the beats
    t_confirm = mixes[1][0]
    repeats = [t for t, _ in mixes[2:] if t not in beats]
    assert repeats == list(range(t_confirm + REPEAT_MS, t_confirm + REPEAT_FOR_MS, REPEAT_MS))


def test_without_the_dynamic_matrix_the_script_reports_and_stops(script: str) -> None:
    ap = Autopilot(script, frame_class=4)
    assert ap.fn is None
    assert ap.texts()[-1].startswith("FTC mixer script not started (FRAME_CLASS 17?)")


def test_standin_keeps_the_documented_refusals() -> None:
    lua = lua53.LuaRuntime(unpack_returned_tuples=True)
    lua.execute(STANDIN.read_text(encoding="utf-8"))
    assert lua.execute("return Motors_dynamic:init(8)") is False          # no table yet
    lua.execute("for i = 0, 7 do Motors_dynamic:add_motor(i, i + 1) end")
    lua.execute("Motors_dynamic:load_factors(motor_factor_table())")
    assert lua.execute("return Motors_dynamic:init(7)") is False          # 8 motors added
    assert lua.execute("return Motors_dynamic:init(8)") is True
    lua.execute("Motors_dynamic:add_motor(8, 9)")                         # refused after init
    assert lua.execute("return STANDIN.enabled[8]") is None
    with pytest.raises(lua53.LuaError, match="out of range"):
        lua.execute("motor_factor_table():roll(12, 0.5)")


@pytest.mark.parametrize("name", ["coax_octo_paper", "coax_octo_interference"])
def test_figures_script_fits_the_default_heap_and_instruction_limit(name: str) -> None:
    export = export_factors(load_airframe(name))
    script = render_script(export)
    ap = Autopilot(script, script_only=True)
    boot, ap.max_instructions = ap.max_instructions, 0
    ap.run_ms(2000)
    idle, ap.max_instructions = ap.max_instructions, 0
    for s in export.sets:
        ap.param_set(s.mask)
        ap.run_ms(PERIOD_MS)
    print(f"\n{name}: {len(export.sets)} sets, script {len(script.encode()) / 1024:.0f} KB, "
          f"Lua heap after boot {ap.heap_bytes / 1024:.0f} KB, VM instructions: boot {boot}, "
          f"poll {idle}, poll that loads {ap.max_instructions}")
    assert max(boot, idle, ap.max_instructions) < VM_I_COUNT / 4
    assert ap.heap_bytes < HEAP_BYTES / 2


def test_script_is_deterministic_and_carries_the_hash(export: FactorExport, script: str) -> None:
    again = render_script(export_factors(load_airframe("coax_octo_paper"), default_table(load_airframe("coax_octo_paper"))))
    assert again == script
    assert export.sha256 in script and f"local HASH24 = {export.hash24}" in script
    assert "{{" not in script


def _nearest_float32(text: str) -> float:
    """The float32 nearest to a decimal text, exactly (what ArduPilot's LUA_32BITS parser
    should give), by comparing the neighbours of the double's float32 in exact decimals."""
    x = Decimal(text)
    f = np.float32(float(text))
    candidates = [np.nextafter(f, np.float32(-np.inf)), f, np.nextafter(f, np.float32(np.inf))]
    return float(min(candidates, key=lambda c: abs(Decimal(float(c)) - x)))


@pytest.mark.parametrize("name", ["coax_octo_paper", "coax_octo_interference"])
def test_factor_text_reads_the_same_as_float32_and_as_double(name: str) -> None:
    # ArduPilot builds Lua with LUA_32BITS (float32 numbers): it reads each factor straight
    # to float32, lupa's Lua to a double that the binding then rounds to float32. The two
    # must agree (no double rounding) for the loaded tables to equal the exported ones.
    script = render_script(export_factors(load_airframe(name)))
    words = re.findall(r"'([-0-9. e+]+)'", script)
    numbers = {w for line in words for w in line.split()}
    assert len(numbers) > 20
    for w in numbers:
        assert _nearest_float32(w) == float(np.float32(float(w))), w


def test_required_params() -> None:
    export = export_factors(load_airframe("coax_octo_paper"))
    params = required_params(export)
    assert params["FRAME_CLASS"] == 17 and params["SCR_ENABLE"] == 1
    assert [params[f"SERVO{k}_FUNCTION"] for k in range(1, 9)] == list(range(33, 41))
    assert {k: params[k] for k in PINNED_PARAMS} == PINNED_PARAMS
    lines = [ln for ln in parm_text(export).splitlines() if not ln.startswith("#")]
    assert lines[0] == "FRAME_CLASS 17" and "MOT_SPIN_MIN 0.15" in lines


def test_parse_statustext_ignores_other_messages() -> None:
    assert parse_statustext("FTC mixer script ready, nominal") == MixerMessage("ready", 0, 0)
    assert parse_statustext("FTC mixer 0x03 loaded: motors 1,2 off") == MixerMessage("loaded", 3, 3)
    assert parse_statustext("Potential Thrust Loss (3)") is None
    assert parse_statustext("FTC mixer 0x03 loaded: garbage") is None


def test_export_command_writes_the_same_bytes_twice(tmp_path: Path) -> None:
    outs = []
    for run in ("a", "b"):
        out, parm = tmp_path / f"{run}.lua", tmp_path / f"{run}.parm"
        proc = subprocess.run([sys.executable, "-m", "ftc_service.cli", "mixers", "export-ardupilot",
                               "--out", str(out), "--params", str(parm)],
                              capture_output=True, text=True, timeout=120, check=False)
        assert proc.returncode == 0, proc.stderr
        assert "FRAME_CLASS 17" in proc.stdout and "SERVO8_FUNCTION 40" in proc.stdout
        outs.append((out.read_bytes(), parm.read_bytes()))
    assert outs[0] == outs[1]
    export = export_factors(load_airframe("coax_octo_paper"))
    assert outs[0][0].decode() == render_script(export) and outs[0][1].decode() == parm_text(export)


def test_export_command_refuses_an_airframe_without_ardupilot_section(tmp_path: Path) -> None:
    text = (Path(__file__).resolve().parents[1] / "mixers" / "airframes" / "coax_octo_paper.toml").read_text()
    bare = tmp_path / "bare.toml"
    bare.write_text(text[:text.index("[ardupilot]")], encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "ftc_service.cli", "mixers", "export-ardupilot",
                           "--airframe", str(bare), "--out", str(tmp_path / "x.lua")],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2 and "[ardupilot]" in proc.stderr


def test_export_to_stdout_keeps_the_summary_on_stderr(capsys: pytest.CaptureFixture[str]) -> None:
    from ftc_service import cli

    assert cli.main(["mixers", "export-ardupilot", "--out", "-", "--json"]) == 0
    out, err = capsys.readouterr()
    export = export_factors(load_airframe("coax_octo_paper"))
    assert out == render_script(export)
    summary = json.loads(err)
    assert summary["hash"] == export.sha256 and summary["ftc_hash"] == export.hash24
    assert summary["sets"] == [s.mask for s in export.sets]
    assert summary["params"] == required_params(export)
