"""One flight of ArduCopter SITL on octo-ftc's plant, with or without octo-ftc, judged
from the plant's truth.

The processes, all on loopback:

* the physics, ``ftc sitl --ardupilot-json`` (the scenario's airframe, noise and wind; its
  scheduled faults are left out, the rig injects them once the vehicle hovers);
* ``arducopter`` (``launch.start_arducopter``) with FRAME_CLASS 4 and its own mixer
  (``mixer = "ardupilot"``), or FRAME_CLASS 17 with octo-ftc's Lua mixer and ``ftc run
  --backend ardupilot`` switching it (``mixer = "octo"``);
* the rig's ground station (:class:`~ftc_service.harness.ardupilot.pilot.Pilot`) on
  ArduPilot's TCP 5760: GUIDED, arm, take off, hold; and its injector on the physics'
  MAVLink port.

Faults come at ``settle_s`` after the hover is reached and ``gap_s`` apart; the flight
lands ``after_s`` after the last. The summary has, per fault, the peak tilt and the
altitude lost until the next (``offline.fault_windows``), the isolations the daemon
reported (``offline.summary.match_faults``) and the outcome.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from ftc_service.harness.ardupilot.launch import find_binary, flight_params, start_arducopter, write_params
from ftc_service.harness.ardupilot.pilot import Pilot, PilotError
from ftc_service.harness.rig import Proc, RigError, ftc_argv, spawn, stop_all, wait_for_listen_port, write_toml

__all__ = ["FlightSpec", "fly"]

DAEMON_PORT = 14570     # ArduPilot's SERIAL1 sends here (udpclient); the daemon listens (+ 10 per instance)
_SIDE_PORT = re.compile(r"MAVLink side port on udpin:([0-9.]+):(\d+)")


@dataclass(frozen=True)
class FlightSpec:
    """What to fly: the scenario (airframe, noise, wind), the mixer, rpm, the faults."""

    scenario: str = "paper-iros2015"
    mixer: Literal["ardupilot", "octo"] = "ardupilot"
    esc_telemetry_hz: float = 0.0
    motors: Sequence[int] = (6, 2, 4, 8)
    altitude_m: float = 5.0
    settle_s: float = 8.0
    gap_s: float = 8.0
    after_s: float = 8.0
    seed: int = 1
    instance: int = 0
    kill_daemon_after: int | None = None  # kill -9 the daemon 1 s after this many failures
    ardupilot: str | None = None
    speedup: float = 1.0  # ArduPilot's --speedup; above 1 only without the daemon (it runs on wall time)
    extra: dict[str, Any] = field(default_factory=dict)


def _scenario_data(name: str) -> dict[str, Any]:
    from mixers.resources import read_named_toml
    from sitl.errors import ScenarioError

    return read_named_toml(name, "sitl", "scenarios", "scenario", ScenarioError)


def _scenario_without_faults(spec: FlightSpec, run_dir: Path) -> Path:
    data = _scenario_data(spec.scenario)
    data.pop("faults", None)
    data["seed"] = spec.seed
    data["duration_s"] = 3600.0
    data.setdefault("sitl", {})["esc_telemetry_hz"] = spec.esc_telemetry_hz
    return write_toml(run_dir / "scenario.toml", data)


def _start_physics(spec: FlightSpec, run_dir: Path) -> tuple[Proc, int]:
    scenario = _scenario_without_faults(spec, run_dir)
    proc = spawn("physics", ftc_argv("sitl", "--ardupilot-json", "--scenario", str(scenario),
                                     "--json-listen", f"udpin:127.0.0.1:{9002 + 10 * spec.instance}",
                                     "--listen", "udpin:127.0.0.1:0", "--log-dir", str(run_dir / "physics"),
                                     "--esc-telemetry-hz", f"{spec.esc_telemetry_hz:g}"), run_dir)
    return proc, wait_for_listen_port(proc, pattern=_SIDE_PORT)


def _start_daemon(spec: FlightSpec, run_dir: Path, physics_port: int, script_hash: int | None) -> Proc:
    ardupilot: dict[str, Any] = {"esc_hz": 100.0 if spec.esc_telemetry_hz > 0 else 0.0}
    if spec.esc_telemetry_hz > 0:
        ardupilot["esc_telemetry_link"] = f"udpout:127.0.0.1:{physics_port}"
    if script_hash is not None:
        ardupilot["script_hash"] = script_hash
    config = write_toml(run_dir / "daemon.toml", {"vehicle_backend": "ardupilot", "ardupilot": ardupilot})
    return spawn("daemon", ftc_argv("run", "--config", str(config), "--backend", "ardupilot",
                                    "--connect", f"udpin:127.0.0.1:{DAEMON_PORT + 10 * spec.instance}",
                                    "--log-dir", str(run_dir / "daemon")), run_dir)


class _Injector:
    """MAV_CMD_INJECT_FAILURE to the physics' MAVLink port, waiting for the ACK."""

    def __init__(self, port: int) -> None:
        from pymavlink import mavutil

        self.link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=252)

    def fail(self, motor: int, timeout_s: float = 3.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.link.mav.command_long_send(1, 1, 420, 0, 101.0, 1.0, float(motor), 0, 0, 0, 0)
            ack = self.link.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.3)
            if ack is not None and ack.command == 420:
                if ack.result != 0:
                    raise PilotError(f"the physics refused to fail motor {motor} (result {ack.result})")
                return
        raise PilotError(f"the physics did not acknowledge the failure of motor {motor}")


def _fly_plan(spec: FlightSpec, pilot: Pilot, injector: _Injector, daemon: Proc | None,
              crashed: Callable[[], bool] = lambda: False) -> dict[str, Any]:
    """Take off, fail the motors, land (unless ``crashed()``: the plant recorded a crash);
    what the pilot saw of the mixer script at the end."""
    pilot.wait_heartbeat()
    pilot.wait_ready_to_fly()
    pilot.arm()
    pilot.takeoff(spec.altitude_m)
    pilot.pump_vehicle(spec.settle_s)
    killed_at = None
    for i, motor in enumerate(spec.motors):
        if i:
            pilot.pump_vehicle(spec.gap_s)
        if daemon is not None and killed_at is None and daemon.popen.poll() is not None:
            # not a flight of ArduPilot with octo-ftc: said, so that --resume flies it again
            raise PilotError(f"the daemon exited (code {daemon.popen.returncode}) before failure {i + 1}; "
                             f"see daemon.err")
        injector.fail(motor)
        if daemon is not None and spec.kill_daemon_after == i + 1:
            pilot.pump_vehicle(1.0)
            daemon.popen.kill()  # kill -9: ArduPilot must fly on with the last mixer
            killed_at = time.monotonic()
    pilot.pump_vehicle(spec.after_s)
    position = pilot.last.get("LOCAL_POSITION_NED")
    end = {"ftc_mix_before_landing": _last_named(pilot, "FTC_MIX"),
           "land_vehicle_s": None if position is None else position.time_boot_ms * 1e-3,
           "daemon_killed_s_before_landing": None if killed_at is None else round(time.monotonic() - killed_at, 2)}
    if crashed():
        return end  # the plant has judged it: nothing to land (a crashed vehicle would hold the wait to its bound)
    pilot.set_mode("LAND")
    deadline = time.monotonic() + 60.0
    while True:  # in 2 s steps, so that a crash during the descent ends the wait
        try:
            pilot.wait("the landing", lambda m: -m.z < 0.3 and abs(m.vz) < 0.1, ["LOCAL_POSITION_NED"],
                       min(2.0, max(0.1, deadline - time.monotonic())))
            return end
        except PilotError:
            if crashed():
                return end
            if time.monotonic() >= deadline:
                raise


def _crash_recorded(run_dir: Path) -> bool:
    """True once the physics' truth log holds a crash record."""
    try:
        return '"kind": "crash"' in (run_dir / "physics" / "truth.jsonl").read_text(encoding="utf-8")
    except OSError:
        return False


def _last_named(pilot: Pilot, name: str) -> float | None:
    """The value of the last NAMED_VALUE_FLOAT ``name`` the pilot received (None: none)."""
    value = pilot.named.get(name)
    return None if value is None else float(value)


def fly(spec: FlightSpec, run_dir: Path) -> dict[str, Any]:
    """Fly ``spec`` in ``run_dir`` and return (and write) its ``summary.json``."""
    from ftc_service.harness.ardupilot.judge import judge
    from mixers.airframe import load_airframe

    binary = find_binary(spec.ardupilot)
    wall0 = time.monotonic()
    run_dir.mkdir(parents=True, exist_ok=True)
    airframe = load_airframe(_scenario_data(spec.scenario).get("airframe", "coax_octo_paper"))
    procs: list[Proc] = []
    error = None
    seen: dict[str, Any] = {}
    try:
        physics, port = _start_physics(spec, run_dir)
        procs.append(physics)
        script, script_hash, daemon = None, None, None
        if spec.mixer == "octo":
            script, script_hash = _export_script(airframe.name, run_dir)
            daemon = _start_daemon(spec, run_dir, port, script_hash)
            procs.append(daemon)
        params = write_params(run_dir / "ardupilot.parm", flight_params(airframe, scripted_mixer=spec.mixer == "octo"))
        serials = {1: f"udpclient:127.0.0.1:{DAEMON_PORT + 10 * spec.instance}"} if spec.mixer == "octo" else {}
        procs.append(start_arducopter(binary, run_dir, params, serials=serials, script=script,
                                      speedup=spec.speedup if spec.mixer == "ardupilot" else 1.0,
                                      instance=spec.instance))
        seen = _fly_plan(spec, Pilot(f"tcp:127.0.0.1:{5760 + 10 * spec.instance}"), _Injector(port), daemon,
                         lambda: _crash_recorded(run_dir))
    except (PilotError, RigError) as err:  # the flight could not be flown: said in its summary
        error = str(err)
    finally:
        codes = stop_all(procs)
    summary = judge(run_dir, spec_dict=asdict(spec), error=error, exit_codes=codes,
                    hold_s=spec.after_s, land_vehicle_s=seen.get("land_vehicle_s"))
    summary.update(seen)
    summary["realtime_factor"] = _realtime_factor(run_dir, time.monotonic() - wall0)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def _realtime_factor(run_dir: Path, wall_s: float) -> float | None:
    """Plant seconds flown per wall second (under the flight's --speedup: the host could not
    keep up, and a daemon had more wall time per vehicle second than in real time)."""
    state = run_dir / "physics" / "state.csv"
    if not state.exists() or wall_s <= 0:
        return None
    lines = state.read_text(encoding="utf-8").splitlines()
    return round(float(lines[-1].split(",")[0]) / wall_s, 3) if len(lines) > 1 else None


def _export_script(airframe_name: str, run_dir: Path) -> tuple[Path, int]:
    """The Lua mixer for ``airframe_name`` in ``run_dir`` and its FTC_HASH."""
    from mixers.airframe import load_airframe
    from mixers.ardupilot.factors import export_factors
    from mixers.ardupilot.lua import render_script

    export = export_factors(load_airframe(airframe_name))
    path = run_dir / "ftc_mixer.lua"
    path.write_text(render_script(export), encoding="utf-8")
    return path, export.hash24
