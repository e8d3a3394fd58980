"""The Lua mixer script octo-ftc ships for ArduPilot, its parameters and its messages.

:func:`render_script` fills ``ftc_mixer.lua.in`` (package data beside this module) with the
factor tables of :mod:`mixers.ardupilot.factors`; the text is deterministic (the same
airframe and table give the same bytes) and carries the tables' hash.
:func:`required_params` lists what ArduPilot must be set to, :func:`parm_text` writes them
as a ``.parm`` file, and :func:`parse_statustext` reads the script's STATUSTEXTs back, so the
companion and the script share one definition of the protocol (docs/ardupilot.md).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from mixers.ardupilot.curve import PINNED_PARAMS
from mixers.ardupilot.factors import COLUMNS, FACTOR_SLOTS, FactorExport, FactorSet

__all__ = [
    "HEARTBEAT_MS", "MixerMessage", "PERIOD_MS", "REPEAT_FOR_MS", "REPEAT_MS", "REQUEST_PARAM",
    "SCRIPT_NAME", "parm_text",
    "parse_statustext", "render_script", "required_params",
]

#: Poll period of SCR_USER1 (ms): the script's ``return update, PERIOD_MS``.
PERIOD_MS = 5
#: Period of the FTC_MIX / FTC_HASH heartbeat (ms).
HEARTBEAT_MS = 1000
#: After a request, FTC_MIX is sent again every REPEAT_MS for REPEAT_FOR_MS (ms): a
#: PARAM_SET repeated with the same value is no new request to the script, so a lost
#: confirmation is covered by these repeats well inside the companion's retry bound.
REPEAT_MS = 20
REPEAT_FOR_MS = 200
#: The parameter the companion sets to request a set.
REQUEST_PARAM = "SCR_USER1"
#: File name the script is installed under (APM/scripts/ on the autopilot's SD card).
SCRIPT_NAME = "ftc_mixer.lua"
#: FRAME_CLASS of ArduPilot's dynamic scripting matrix.
FRAME_CLASS_DYNAMIC = 17
#: ArduPilot's SERVOn_FUNCTION of Motor1 (Motor k = 32 + k).
_MOTOR1_FUNCTION = 33

_TEMPLATE = Path(__file__).resolve().parent / "ftc_mixer.lua.in"
_PLACEHOLDER = re.compile(r"\{\{([A-Z0-9_]+)\}\}")


def _lua_number(x: float) -> str:
    """Shortest round-trip decimal of a double (Lua reads it back exactly)."""
    text = repr(float(x))
    if text in ("inf", "-inf", "nan"):
        raise ValueError(f"factor {x!r} is not finite")
    return "0" if text in ("0.0", "-0.0") else text


def _set_lines(s: FactorSet) -> str:
    what = "nominal" if not s.failed else (
        "ArduPilot motors " + ",".join(str(k + 1) for k in range(s.factors.shape[0]) if s.mask >> k & 1)
        + " off = airframe motors " + ",".join(map(str, s.failed)))
    note = "" if s.yaw_held else ", yaw column 0 (yaw not held)"
    cols = [f"    '{' '.join(_lua_number(x) for x in s.factors[:, c])}', -- {name}"
            for c, name in enumerate(COLUMNS)]
    return (f"  [0x{s.mask:02X}] = {{ -- {what}; {s.status.value}{note}\n"
            + "\n".join(cols) + "\n  },")


def render_script(export: FactorExport) -> str:
    """The Lua script text for ``export`` (deterministic bytes, ends with a newline)."""
    n = len(export.motor_order)
    values = {
        "HASH": export.sha256, "HASH6": export.sha256[:6], "HASH24": str(export.hash24),
        "AIRFRAME": export.airframe_name, "AIRFRAME_HASH": export.airframe_hash[:16],
        "FRAME_CLASS": str(export.frame_class), "FRAME_TYPE": str(export.frame_type),
        "MOTOR_ORDER": ", ".join(map(str, export.motor_order)), "N_MOTORS": str(n),
        "N_SLOTS": str(FACTOR_SLOTS), "PERIOD_MS": str(PERIOD_MS), "HEARTBEAT_MS": str(HEARTBEAT_MS),
        "REPEAT_MS": str(REPEAT_MS), "REPEAT_FOR_MS": str(REPEAT_FOR_MS),
        "TEST_ORDER": ", ".join(map(str, export.testing_order)),
        "SETS": "\n".join(_set_lines(s) for s in export.sets),
    }
    text = _TEMPLATE.read_text(encoding="utf-8")
    missing = set(_PLACEHOLDER.findall(text)) - set(values)
    if missing:
        raise KeyError(f"{_TEMPLATE.name}: no value for {sorted(missing)}")
    return _PLACEHOLDER.sub(lambda m: values[m.group(1)], text)


def required_params(export: FactorExport) -> dict[str, float]:
    """The ArduPilot parameters the script needs, in the order they are written.

    FRAME_CLASS 17, SERVOk_FUNCTION = Motor k, scripting on, and the thrust-curve values both
    ends pin (:data:`mixers.ardupilot.curve.PINNED_PARAMS`). The default scripting heap
    (SCR_HEAP_SIZE) holds the script (docs/ardupilot.md, "Memory"), so it is not set.
    """
    params: dict[str, float] = {"FRAME_CLASS": float(FRAME_CLASS_DYNAMIC), "SCR_ENABLE": 1.0}
    for k in range(1, len(export.motor_order) + 1):
        params[f"SERVO{k}_FUNCTION"] = float(_MOTOR1_FUNCTION + k - 1)
    params.update(PINNED_PARAMS)
    return params


def parm_text(export: FactorExport) -> str:
    """:func:`required_params` as a ``.parm`` file (``NAME value`` lines, MAVProxy / Mission
    Planner format), headed by comments naming the airframe and the table hash."""
    lines = [f"# ArduPilot parameters for octo-ftc's Lua mixer {SCRIPT_NAME}",
             f"# airframe {export.airframe_name}, factor table hash {export.sha256}"]
    lines += [f"{name} {value:g}" for name, value in required_params(export).items()]
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class MixerMessage:
    """A STATUSTEXT of the script, read back.

    Attributes
    ----------
    kind : ``"ready"``, ``"loaded"`` or ``"refused"``.
    mask : the set loaded (``loaded``, ``ready``: 0) or the mask refused (``None`` when the
        refused value was not an integer mask: the script then prints another integer in
        decimal, e.g. ``-1`` or ``256``, or ``0x??`` for a fraction, NaN or a huge value).
    kept : for ``refused``, the mask the script keeps; else the one now loaded.
    text : the refused value as the script printed it (``refused``), else ``""``.
    """

    kind: str
    mask: int | None
    kept: int
    text: str = ""


_LOADED = re.compile(r"^FTC mixer 0x([0-9A-F]{2,}) loaded: (nominal|motors [0-9,]+ off)$")
_REFUSED = re.compile(r"^FTC mixer (\S+) refused \(unknown set\), keeping 0x([0-9A-F]{2,})$")
_READY = "FTC mixer script ready, nominal"


def parse_statustext(text: str) -> MixerMessage | None:
    """The script's message in ``text``, or ``None`` if it is not one of them."""
    text = text.rstrip("\x00").strip()
    if text == _READY:
        return MixerMessage("ready", 0, 0)
    m = _LOADED.match(text)
    if m:
        mask = int(m.group(1), 16)
        return MixerMessage("loaded", mask, mask)
    m = _REFUSED.match(text)
    if m:
        shown = m.group(1)
        refused = int(shown[2:], 16) if re.fullmatch(r"0x[0-9A-F]{2,}", shown) else None
        return MixerMessage("refused", refused, int(m.group(2), 16), shown)
    return None
