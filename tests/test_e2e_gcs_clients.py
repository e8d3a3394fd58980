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

from ftc_service.events import read_events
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
        texts = tel.subscribe_status_text()
        await fail.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 6)
        out["text"] = await _first(texts, lambda s: "mixer {6}" in s.text, 10.0)
        await asyncio.sleep(2.0)  # flying on the remaining seven
        await act.land()
        out["landed"] = await _first(tel.subscribe_landed_state(), lambda s: s.name == "ON_GROUND", 40.0)
        await act.disarm()
        out["disarmed"] = not await _first(tel.subscribe_armed(), lambda a: not a, 10.0)
    finally:
        sdk.destroy()


@pytest.mark.timeout(150)
def test_mavsdk_flies_take_off_go_to_failure_and_landing(tmp_path):
    pytest.importorskip("mavsdk")
    port = free_udp_port()
    procs = start_rig(tmp_path, port)
    out: dict = {}
    try:
        asyncio.run(asyncio.wait_for(_mavsdk_flight(port, out), 120.0))
    finally:
        codes = stop_all(procs)
    assert codes == {"ftc-sitl": 0, "ftc-run": 0}, (codes, procs[1].stderr()[-2000:])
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
