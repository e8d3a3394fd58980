"""Flying octo-ftc from the ground stations people use: MAVSDK (its native binding, in
process) and MAVProxy (a real ``mavproxy.py`` process driven through a pty), each against
a realtime SITL through the daemon's GCS link (``control = "gcs"``), on loopback with
ports from the OS; and stock ``mavlogdump.py`` reading the flight log's ESC telemetry.

What happened to the vehicle is read from the SITL's own logs (truth.jsonl, state.csv).
"""

from __future__ import annotations

import asyncio
import csv
import math
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ftc_service.control.events import read_events
from ftc_service.harness.rig import Proc, ftc_argv, spawn, stop_all, wait_for_listen_port

pytestmark = [pytest.mark.e2e]
EARTH_RADIUS_M = 6378137.0


def free_udp_port() -> int:
    """A UDP port the OS says is free now (the ground station binds it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def start_rig(run_dir: Path, gcs_port: int, **env: str) -> list[Proc]:
    """Realtime SITL and a daemon under ground-station control sending to ``gcs_port``."""
    sitl = spawn("ftc-sitl", ftc_argv("sitl", "--realtime", "--listen", "udpin:127.0.0.1:0",
                                      "--log-dir", str(run_dir)), run_dir)
    try:
        port = wait_for_listen_port(sitl)
    except Exception:
        stop_all([sitl])
        raise
    daemon = spawn("ftc-run", ftc_argv("run", "--connect", f"udpout:127.0.0.1:{port}", "--gcs",
                                       f"udpout:127.0.0.1:{gcs_port}", "--log-dir", str(run_dir)), run_dir,
                   env={"FTC_CONTROL": "gcs", "FTC_GCS_ALLOW_INJECT": "true", **env})
    return [sitl, daemon]


def truth_track(run_dir: Path) -> list[tuple[float, float, float, float]]:
    """(t, north, east, altitude) of the SITL's true state."""
    with open(run_dir / "state.csv", newline="") as f:
        return [(float(r["t_s"]), float(r["x_m"]), float(r["y_m"]), -float(r["z_m"])) for r in csv.DictReader(f)]


# ------------------------------------------------------------------------------ MAVSDK
async def _first(gen, pred=lambda x: True, timeout_s: float = 20.0):
    async def scan():
        async for item in gen:
            if pred(item):
                return item
    return await asyncio.wait_for(scan(), timeout_s)


async def _mavsdk_flight(port: int, out: dict) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.failure import FailureAsync
    from mavsdk.asyncio.plugins.info import InfoAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.failure import FailureType, FailureUnit

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(30.0)
        assert system is not None, "MAVSDK found no autopilot"
        info, tel, act, fail = InfoAsync(system), TelemetryAsync(system), ActionAsync(system), FailureAsync(system)
        out["version"] = await info.get_version()
        out["position"] = await _first(tel.subscribe_position())
        home = out["home"] = await _first(tel.subscribe_home())
        await act.arm()
        out["armed"] = await _first(tel.subscribe_armed(), lambda a: a)
        await act.set_takeoff_altitude(3.0)
        await act.takeoff()
        out["up"] = await _first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.8, 30.0)
        out["mode_up"] = await _first(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD", 10.0)
        target_lat = home.latitude_deg + math.degrees(5.0 / EARTH_RADIUS_M)
        await act.goto_location(target_lat, home.longitude_deg, home.absolute_altitude_m + 3.0, float("nan"))
        out["there"] = await _first(tel.subscribe_position(),
                                    lambda p: abs(p.latitude_deg - target_lat) * 111320.0 < 0.4, 30.0)
        # subscribe first (an async generator subscribes when first iterated), then inject
        text = asyncio.ensure_future(_first(tel.subscribe_status_text(), lambda s: "mixer {6}" in s.text, 15.0))
        await asyncio.sleep(0.5)
        await fail.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 6)
        out["text"] = await text
        await asyncio.sleep(2.0)  # flying on the remaining seven
        await act.land()
        out["landed"] = await _first(tel.subscribe_landed_state(), lambda s: s.name == "ON_GROUND", 40.0)
        await act.disarm()
        out["disarmed"] = not await _first(tel.subscribe_armed(), lambda a: not a, 10.0)
    finally:
        sdk.destroy()


@pytest.fixture(scope="module")
def mavsdk_flight(tmp_path_factory):
    """One MAVSDK flight (its results and the run directory), shared by the tests below."""
    pytest.importorskip("mavsdk")
    run_dir = tmp_path_factory.mktemp("mavsdk")
    port = free_udp_port()
    procs = start_rig(run_dir, port)
    out: dict = {}
    try:
        asyncio.run(asyncio.wait_for(_mavsdk_flight(port, out), 120.0))
    finally:
        out["codes"] = stop_all(procs)
        out["daemon_stderr"] = procs[1].stderr()[-2000:]
    return run_dir, out


@pytest.mark.timeout(150)
def test_mavsdk_flies_take_off_go_to_failure_and_landing(mavsdk_flight):
    tmp_path, out = mavsdk_flight
    assert out["codes"] == {"ftc-sitl": 0, "ftc-run": 0}, out["daemon_stderr"]
    v = out["version"]
    assert (v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch) == (0, 1, 0)  # octo-ftc's own version
    assert abs(out["position"].latitude_deg - 47.397742) < 1e-5 and out["home"].absolute_altitude_m == \
        pytest.approx(488.0, abs=0.1)
    assert out["armed"] and out["disarmed"] and out["text"].text == "FTC: motor 6 failed, mixer {6} active"
    # what the vehicle did (the SITL's truth): up to 3 m, 5 m north, landed there, no crash
    truth = read_events(tmp_path / "truth.jsonl")
    kinds = [r["kind"] for r in truth]
    assert "crash" not in kinds and "touchdown" in kinds
    fault = next(r for r in truth if r["kind"] == "fault_injected")
    assert (fault["motor"], fault["type"], fault["source"]) == (6, "off", "mavlink")
    track = truth_track(tmp_path)
    assert max(a for *_, a in track) == pytest.approx(3.0, abs=0.35)
    at_fault = [p for p in track if p[0] >= fault["t_s"]]
    assert math.hypot(at_fault[0][1], at_fault[0][2]) == pytest.approx(5.0, abs=0.5)
    assert at_fault[-1][3] < 0.1 and math.hypot(at_fault[-1][1] - 5.0, at_fault[-1][2]) < 1.0
    events = read_events(tmp_path / "events.jsonl")
    assert [e["motor"] for e in events if e["kind"] == "fault_isolated"] == [6]


@pytest.mark.timeout(150)
def test_stock_mavlogdump_prints_every_motors_rpm_from_flight_tlog(mavsdk_flight):
    """ESC_TELEMETRY_1_TO_4 / 5_TO_8 (ArduPilot's, in the ardupilotmega dialect stock
    mavlogdump.py reads by default) in the daemon's flight.tlog: every motor's rpm, and
    motor 6 stopped after its failure."""
    tmp_path, _ = mavsdk_flight
    tool = shutil.which("mavlogdump.py", path=os.path.dirname(sys.executable)) or shutil.which("mavlogdump.py")
    assert tool is not None
    run = subprocess.run([sys.executable, tool, "--types", "ESC_TELEMETRY_1_TO_4,ESC_TELEMETRY_5_TO_8",
                          str(tmp_path / "flight.tlog")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    rows = re.findall(r"(ESC_TELEMETRY_(?:1_TO_4|5_TO_8)) \{.*?rpm : \[(\d+), (\d+), (\d+), (\d+)\]", run.stdout)
    low = [list(map(int, r[1:])) for r in rows if r[0] == "ESC_TELEMETRY_1_TO_4"]
    high = [list(map(int, r[1:])) for r in rows if r[0] == "ESC_TELEMETRY_5_TO_8"]
    assert len(low) > 100 and len(high) > 100
    hover = [a + b for a, b in zip(low, high) if min(a + b) > 1500]
    assert hover, "no sample with all eight motors spinning"
    after = [b for b in high if b[0] > 1500 and b[2] > 1500 and b[1] < 100]  # motors 5, 7 on, 6 stopped
    assert after, "motor 6 never shows stopped"


# ----------------------------------------------------------------------------- MAVProxy
def _mission_file(path: Path, points: list[tuple[float, float]], alt_m: float) -> Path:
    """A QGC WPL 110 file: take-off, the waypoints (north, east m of the origin), land."""
    from ftc_link.geo import DEFAULT_ORIGIN

    def ll(n: float, e: float) -> str:
        lat, lon, _ = DEFAULT_ORIGIN.to_global(n, e, 0.0)
        return f"{lat:.7f}\t{lon:.7f}"

    rows = [f"0\t1\t3\t22\t0\t0\t0\t0\t{ll(0, 0)}\t{alt_m}\t1"]
    rows += [f"{i}\t0\t3\t16\t0\t0\t0\t0\t{ll(n, e)}\t{alt_m}\t1" for i, (n, e) in enumerate(points, 1)]
    rows.append(f"{len(points) + 1}\t0\t3\t21\t0\t0\t0\t0\t{ll(*points[-1])}\t0\t1")
    path.write_text("QGC WPL 110\n" + "\n".join(rows) + "\n")
    return path


@pytest.mark.timeout(150)
def test_mavproxy_shows_armed_and_mode_flies_a_mission_prints_the_texts_and_fetches_params_fast(tmp_path):
    pexpect = pytest.importorskip("pexpect")
    mavproxy = shutil.which("mavproxy.py", path=os.path.dirname(sys.executable)) or shutil.which("mavproxy.py")
    if mavproxy is None:
        pytest.skip("mavproxy.py not installed")
    port = free_udp_port()
    points = [(8.0, 0.0), (8.0, 8.0), (0.0, 8.0)]
    mission = _mission_file(tmp_path / "mission.txt", points, 3.0)
    procs = start_rig(tmp_path, port)
    transcript = tmp_path / "mavproxy.log"
    seen: dict[str, float] = {}
    child = None
    try:
        child = pexpect.spawn(sys.executable, [mavproxy, "--master", f"udpin:127.0.0.1:{port}", "--no-state",
                                               "--default-modules", "wp,param,mode,arm,cmdlong,misc"],
                              encoding="utf-8", timeout=30, cwd=str(tmp_path))
        child.logfile_read = transcript.open("w")
        child.expect("Detected vehicle 1:1")
        child.expect("LOITER>")  # PX4's name of the mode, in the prompt
        t0 = time.monotonic()
        child.sendline("param fetch")
        child.expect(r"Received (\d+) parameters")
        seen["param_fetch_s"] = time.monotonic() - t0
        child.sendline(f"wp load {mission}")
        child.expect("Sent all 5 waypoints")
        child.expect("MISSION_ACK: TYPE_MISSION: ACCEPTED")
        child.sendline("arm throttle")
        child.expect("ARMED")
        # MAVProxy 1.8's "mode MISSION" passes PX4's mode triple where a number goes (it fails
        # for every PX4 vehicle); DO_SET_MODE with that triple is what it would send
        child.sendline("long DO_SET_MODE 29 4 4")
        child.expect("MISSION>")
        child.expect("waypoint 2", timeout=40)  # flying the leg to the second waypoint
        child.sendline("long INJECT_FAILURE 101 1 3 0 0 0 0")
        child.expect(r"FTC: motor 3 failed, mixer \{3\} active", timeout=10)
        child.expect("waypoint 4", timeout=40)  # the landing item
        child.expect("DISARMED", timeout=60)  # landed, disarmed by itself
        child.sendline("exit")
    finally:
        if child is not None:
            child.close(force=True)
        codes = stop_all(procs)
    assert codes == {"ftc-sitl": 0, "ftc-run": 0}
    assert seen["param_fetch_s"] < 2.0
    truth = read_events(tmp_path / "truth.jsonl")
    assert "crash" not in [r["kind"] for r in truth]
    fault = next(r for r in truth if r["kind"] == "fault_injected")
    track = truth_track(tmp_path)
    # every waypoint was passed within 1 m, the failure came in flight, it landed at the last one
    for n, e in points:
        assert min(math.hypot(p[1] - n, p[2] - e) for p in track if p[3] > 2.0) < 1.0, (n, e)
    assert next(p[3] for p in track if p[0] >= fault["t_s"]) > 2.0
    assert track[-1][3] < 0.1 and math.hypot(track[-1][1] - 0.0, track[-1][2] - 8.0) < 1.0
