"""Starting ArduCopter SITL against octo-ftc's JSON physics.

The binary is the user's: built from ArduPilot's source with ArduPilot's own build
(``./waf configure --board sitl && ./waf copter``), never shipped here. Its path comes
from ``--ardupilot PATH`` or the environment variable ``OCTO_FTC_ARDUPILOT_SITL``.

Each flight runs ``arducopter`` in a fresh directory holding its parameter file (the
values :func:`flight_params` pins: the frame, the thrust curve the physics assumes, the
barometer's ground temperature) and, for the switched mixer, ``scripts/`` with the Lua
script ``ftc mixers export-ardupilot`` writes (ArduPilot's SITL looks for ``./scripts``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from ftc_service.harness.rig import Proc, spawn
from mixers.airframe import Airframe
from mixers.ardupilot.curve import PINNED_PARAMS

__all__ = ["ENV_VAR", "ArdupilotMissing", "find_binary", "flight_params", "start_arducopter", "write_params"]

ENV_VAR = "OCTO_FTC_ARDUPILOT_SITL"


class ArdupilotMissing(RuntimeError):
    """No ArduCopter SITL binary was given (the message says how to give one)."""


def find_binary(path: str | os.PathLike[str] | None = None) -> Path:
    """The ArduCopter SITL binary: ``path``, else ``$OCTO_FTC_ARDUPILOT_SITL``."""
    given = path if path is not None else os.environ.get(ENV_VAR)
    if not given:
        raise ArdupilotMissing(f"no ArduCopter SITL binary: set {ENV_VAR}=/path/to/arducopter (built with "
                               f"ArduPilot's ./waf configure --board sitl && ./waf copter) or pass --ardupilot")
    binary = Path(given).expanduser()
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        raise ArdupilotMissing(f"{binary} is not an executable file ({ENV_VAR} or --ardupilot)")
    return binary


def flight_params(airframe: Airframe, *, scripted_mixer: bool) -> dict[str, float]:
    """The parameters a flight pins: ArduPilot's frame for ``airframe``, or FRAME_CLASS 17 with
    the octo-ftc script, the thrust curve of the physics, and the barometer's ground temperature."""
    frame = airframe.ardupilot
    if frame is None:
        raise ValueError(f"airframe {airframe.name} has no [ardupilot] section: ArduPilot cannot fly it")
    params: dict[str, float] = dict(PINNED_PARAMS)
    params.update({
        "FRAME_CLASS": 17.0 if scripted_mixer else float(frame.frame_class),
        "FRAME_TYPE": float(frame.frame_type),
        "MOT_SPIN_ARM": 0.10,
        "MOT_THST_HOVER": round(airframe.hover_thrust_n / airframe.max_thrust_n, 4),
        # SITL's barometer: the standard atmosphere's temperature at the default home (584 m),
        # so the baro reads the physics' true height.
        "BARO_GND_TEMP": 11.2,
        # The rig flies without RC, a battery monitor or a calibrated compass set-up.
        "ARMING_CHECK": 0.0,
    })
    for k in range(1, len(frame.motor_order) + 1):
        params[f"SERVO{k}_FUNCTION"] = float(32 + k)  # ArduPilot motor k on output k
    if scripted_mixer:
        params["SCR_ENABLE"] = 1.0
    return params


def write_params(path: Path, params: Mapping[str, float]) -> Path:
    """An ArduPilot parameter file (``NAME VALUE`` lines), sorted, for ``--defaults``."""
    path.write_text("".join(f"{k} {v:.9g}\n" for k, v in sorted(params.items())), encoding="utf-8")
    return path


def start_arducopter(binary: Path, run_dir: Path, params_file: Path, *, json_host: str = "127.0.0.1",
                     serials: Mapping[int, str] | None = None, script: Path | None = None,
                     speedup: float = 1.0, instance: int = 0) -> Proc:
    """``arducopter`` with JSON physics at ``json_host`` (UDP 9002), in ``run_dir``.

    ``serials`` maps a SERIALn to ArduPilot's port syntax (``udpclient:127.0.0.1:14570``);
    SERIAL0 stays TCP 5760, where the rig's ground station connects. ``instance`` moves
    ArduPilot's ports by 10 each (TCP 5760 + 10 I, JSON 9002 + 10 I), so flights can run side
    by side. ``script``, when given, is copied to ``run_dir/scripts/``.
    """
    if script is not None:
        (run_dir / "scripts").mkdir(exist_ok=True)
        (run_dir / "scripts" / script.name).write_bytes(script.read_bytes())
    argv = [str(binary), "--model", f"JSON:{json_host}", "--speedup", f"{speedup:g}", "-w",
            "--defaults", str(params_file), f"-I{instance}"]
    for n, port in sorted((serials or {}).items()):
        argv += [f"--serial{n}", port]
    return spawn("arducopter", argv, run_dir)
