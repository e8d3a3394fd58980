"""A first run that works (issue 21): the SITL's numba kernels are compiled or loaded before
it says it is ready, and ``ftc demo`` on a fresh clone with a cold cache passes under load.

- after :func:`sitl.warmup.warm_up`, a SITL session (lockstep motor commands, failures
  injected now and at a time, a parachute release) and a simulated flight with every
  fault kind compile nothing more (in a fresh interpreter: what one process compiled
  stays compiled);
- with no cache directory numba could write, ``NUMBA_CACHE_DIR`` falls back to the
  temporary directory and the kernels are cached there;
- ``ftc sitl`` prints "listening" only after the warm-up;
- the tracked files copied to a new directory, an empty ``NUMBA_CACHE_DIR``, ``ftc demo``
  under ``nice -n 19`` with a busy process beside it: exit code 0.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# a SITL session in process and a short simulated flight, after the warm-up: which kernels
# gained a compiled signature (none may)
SERVICE_AFTER_WARM_UP = r"""
import json, socket, sys
from pymavlink.dialects.v20 import common as mav
from sitl.warmup import kernels, warm_up

report = warm_up()
before = {name: len(k.signatures) for name, k in kernels()}

from sitl.endpoint import VehicleEndpoint
from sitl.plant import Plant, PlantConfig
from sitl.truth import RunLogs

log_dir = sys.argv[1]
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
addr = ("127.0.0.1", 9)  # nobody: the answers go nowhere
plant = Plant("coax_octo_paper", PlantConfig(parachute=True, parachute_min_altitude_m=0.0), seed=3)
logs = RunLogs(log_dir + "/sitl")
logs.attach(plant)
ep = VehicleEndpoint(plant, sock, lockstep=True, logs=logs, log=lambda text: None)
link = mav.MAVLink(None, srcSystem=255, srcComponent=190)
ctrl = mav.MAVLink(None, srcSystem=1, srcComponent=191)

def send(msg, src=link):
    ep.handle_datagram(msg.pack(src), addr)
    src.seq = (src.seq + 1) % 256

def inject(motor, kind, eff=0.0, at=0.0):
    send(link.command_long_encode(1, 1, mav.MAV_CMD_INJECT_FAILURE, 0, mav.FAILURE_UNIT_SYSTEM_MOTOR,
                                  kind, motor, eff, at, 0.0, 0.0))

send(link.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE))
inject(6, 1, at=3.0)
for k in range(800):
    if k == 300:
        inject(3, 2)
    if k == 350:
        inject(2, 5, eff=0.5)
    if k == 400:
        inject(4, 4)
    if k == 200:
        send(ctrl.command_long_encode(1, 1, mav.MAV_CMD_DO_PARACHUTE, 0, 2, 0, 0, 0, 0, 0, 0), ctrl)
    send(ctrl.set_actuator_control_target_encode(0, 0, 1, 1, [0.75] * 8), ctrl)
logs.close()
sock.close()

from sitl.scenario import parse_scenario
from ftc_service.harness.simulate import run_simulation

faults = [{"t_s": 2.0, "motor": 6, "type": "stuck"}, {"t_s": 2.5, "motor": 2, "type": "partial",
          "effectiveness": 0.4}, {"t_s": 3.0, "motor": 4, "type": "prop_loss"}]
sc = parse_scenario({"name": "warm-up-check", "duration_s": 4.0, "flight": {"takeoff_s": 0.2, "altitude_m": 1.0, "land_s": 3.5},
                     "faults": faults, "sitl": {"gusts": True}})
run_simulation(sc, log_dir + "/simulate")
after = {name: len(k.signatures) for name, k in kernels()}
print(json.dumps({"report": report.as_dict(), "before": before, "after": after, "t_s": plant.t_s,
                  "faults": ep.counters["faults_accepted"], "parachute": plant.parachute_released}))
"""


def _env(**extra: str) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), **extra}
    return env


@pytest.mark.timeout(300)
def test_after_the_warm_up_the_sitl_and_simulate_compile_nothing(tmp_path):
    proc = subprocess.run([sys.executable, "-c", SERVICE_AFTER_WARM_UP, str(tmp_path)], env=_env(),
                          capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["t_s"] == pytest.approx(4.0) and out["faults"] == 4 and out["parachute"]
    grown = {name: (n, out["after"][name]) for name, n in out["before"].items() if out["after"][name] != n}
    assert grown == {}, f"compiled in service after the warm-up: {grown}"
    report = out["report"]
    assert report["kernels"] >= 1 and report["cache_dir"] and report["compiled"] + report["loaded"] >= 1
    # every kernel is reached (sensor_readings by the plant's sense, lockstep_readings by its lockstep)
    assert report["missed"] == []


@pytest.mark.timeout(300)
def test_without_a_writable_cache_directory_the_kernels_go_to_the_temporary_directory(tmp_path):
    script = (
        "import os, sitl.warmup as w\n"
        "w._writable = lambda path: False\n"   # neither the package nor the user's cache directory
        "print(w.ensure_cache_dir())\n"
        "from sitl import physics\n"
        "import numpy as np\n"
        "physics.rotor_thrusts(np.zeros(21), np.ones(24), np.zeros(32), np.zeros(23), np.zeros(8))\n"
        "print(w.cache_dir())\n")
    env = _env(TMPDIR=str(tmp_path))
    env.pop("NUMBA_CACHE_DIR", None)
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    chosen, used = proc.stdout.split()
    assert chosen == str(tmp_path / f"octo-ftc-numba-{os.getuid()}")
    assert used.startswith(chosen) and any(Path(used).glob("physics.rotor_thrusts-*.nbi"))


def test_a_set_cache_directory_is_left_alone(monkeypatch):
    from sitl import warmup

    monkeypatch.setenv("NUMBA_CACHE_DIR", "/somewhere/else")
    assert warmup.ensure_cache_dir() is None and os.environ["NUMBA_CACHE_DIR"] == "/somewhere/else"


def test_kernels_are_found_in_the_sitl_modules():
    from numba.core.dispatcher import Dispatcher

    from sitl import physics
    from sitl.warmup import kernels

    found = dict(kernels())
    assert all(isinstance(k, Dispatcher) for k in found.values())
    assert all(name.startswith("sitl.") for name in found)
    assert len(found) == len({id(k) for k in found.values()})   # re-exports counted once
    if isinstance(getattr(physics, "integrate", None), Dispatcher):
        assert "sitl.physics.integrate" in found and "sitl.sensors.integrate" not in found


# ----- the first run, from outside ---------------------------------------------------------

SHORT_SCENARIO = """\
# a short flight for the first-run test: take-off, one motor off, landing
name = "first-run"
duration_s = 10.0
seed = 1
airframe = "coax_octo_paper"

[flight]
takeoff_s = 0.5
altitude_m = 1.0
land_s = 6.0

[[faults]]
t_s = 3.5
motor = 6
type = "off"
"""


def _fresh_copy(dest: Path) -> Path:
    """The repository's tracked files (as they are in the work tree) copied to ``dest``."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: no tracked files to copy")
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, timeout=60)
    if listed.returncode != 0:
        pytest.skip(f"git ls-files failed: {listed.stderr.decode(errors='replace')[-300:]}")
    for rel in listed.stdout.decode().split("\0"):
        src = ROOT / rel
        if rel and src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    return dest


@pytest.mark.e2e
@pytest.mark.timeout(200)
def test_a_fresh_clone_with_a_cold_cache_flies_the_demo_niced_on_a_busy_machine(tmp_path):
    clone = _fresh_copy(tmp_path / "clone")
    assert not list((clone / "sitl").glob("__pycache__"))
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    (tmp_path / "short.toml").write_text(SHORT_SCENARIO, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(clone), "NUMBA_CACHE_DIR": str(cache)}
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
    try:
        t0 = time.monotonic()
        # its own session, so that a demo past the bound is stopped with the processes it started
        demo = subprocess.Popen(
            ["nice", "-n", "19", sys.executable, "-m", "ftc_service.cli", "demo", "--scenario",
             str(tmp_path / "short.toml"), "--out", str(tmp_path / "run"), "--timeout", "150"],
            cwd=clone, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            start_new_session=True)
        try:
            stdout, stderr = demo.communicate(timeout=170)
        except subprocess.TimeoutExpired:
            os.killpg(demo.pid, signal.SIGKILL)
            stdout, stderr = demo.communicate()
        wall_s = time.monotonic() - t0
    finally:
        hog.kill()
        hog.wait(10)
    err_file = tmp_path / "run" / "ftc-sitl.err"
    sitl_err = err_file.read_text(encoding="utf-8", errors="replace") if err_file.exists() else ""
    assert demo.returncode == 0, f"after {wall_s:.0f} s: {stdout[-2000:]}\n{stderr[-2000:]}\n{sitl_err[-2000:]}"
    assert "OK: vehicle survived, 1 of 1 isolations correct" in stdout
    # the kernels were compiled in this run, into the empty cache, before the SITL listened
    ready = sitl_err.find("numba kernels in")
    assert 0 <= ready < sitl_err.find("listening on"), sitl_err[-2000:]
    assert f"cache: {cache}" in sitl_err and any(cache.rglob("*.nbi"))
    print(f"cold-cache demo, niced beside a busy process: {wall_s:.1f} s wall")
