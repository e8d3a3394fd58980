"""The ground-station mission trial: a realtime SITL and the daemon under ground-station
control, flown by a scripted ground station (pymavlink) through the daemon's GCS link.

    python -m ftc_service.harness.gcs_mission --out DIR [--profile radio|lan] [--json]

The ground station uploads a mission over the mission protocol (take-off to 10 m, five
waypoints at 10 m and 3 m/s, land at the last one), arms, switches to MISSION and, half
way along the second leg and the fourth, injects the failure of motor 6 and then motor 2
(MAV_CMD_INJECT_FAILURE through the relay). The run ends when the vehicle has landed
and disarmed. From the SITL's truth (``state.csv``, ``truth.jsonl``) and the daemon's
``stopped`` event it reports:

- ``cross_track_m``: distance of the true track from the mission's legs while flying
  them (maximum, RMS, and the maximum per leg);
- ``landing_ned_m`` and ``landing_error_m``: where it touched down, and how far from the
  last waypoint;
- ``gcs_bytes_per_s``: the relay's bytes towards the GCS (``to_gcs_bytes``) over the
  flight's wall time (``flight_wall_s``), the link budget of the ``radio`` profile;
- the mission items reached, the isolations and whether the vehicle crashed.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

from ftc_link.geo import DEFAULT_ORIGIN
from ftc_service.harness.rig import ftc_argv, spawn, stop_all, wait_for_listen_port

__all__ = ["WAYPOINTS_M", "ALTITUDE_M", "SPEED_M_S", "FAILURES", "fly_mission", "cross_track", "main"]

#: The mission's waypoints (north, east of the take-off point, m).
WAYPOINTS_M = ((20.0, 0.0), (20.0, 20.0), (0.0, 20.0), (0.0, 40.0), (20.0, 40.0))
ALTITUDE_M = 10.0
SPEED_M_S = 3.0
#: (leg, motor): the motor fails half way along that leg (leg k flies to waypoint k).
FAILURES = ((2, 6), (4, 2))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _segments() -> list[tuple[tuple[float, float], tuple[float, float]]]:
    points = [(0.0, 0.0), *WAYPOINTS_M]
    return list(zip(points[:-1], points[1:]))


def _distance_to_segment(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    ax, ay = b[0] - a[0], b[1] - a[1]
    length2 = ax * ax + ay * ay
    u = 0.0 if length2 == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / length2))
    return math.hypot(p[0] - a[0] - u * ax, p[1] - a[1] - u * ay)


def cross_track(track: list[tuple[float, float, float, float]]) -> dict[str, Any]:
    """Cross-track error of ``track`` ((t, north, east, altitude) of the truth, from the
    end of the climb to the start of the landing: above 90 % of the mission altitude):
    each sample's distance to the nearest leg."""
    legs = _segments()
    per_leg = [0.0] * len(legs)
    errors = []
    for _, n, e, alt in track:
        if alt < 0.9 * ALTITUDE_M:
            continue
        d = [_distance_to_segment((n, e), a, b) for a, b in legs]
        k = min(range(len(d)), key=d.__getitem__)
        per_leg[k] = max(per_leg[k], d[k])
        errors.append(d[k])
    if not errors:
        return {"max": None, "rms": None, "per_leg_max": per_leg, "samples": 0}
    return {"max": round(max(errors), 3), "rms": round(math.sqrt(sum(x * x for x in errors) / len(errors)), 3),
            "per_leg_max": [round(x, 3) for x in per_leg], "samples": len(errors)}


def _mission_items(mav: Any) -> list[Any]:
    m = mav
    items = []
    o = DEFAULT_ORIGIN
    lat0, lon0, _ = o.to_global(0.0, 0.0, 0.0)
    items.append((m.MAV_CMD_NAV_TAKEOFF, lat0, lon0, ALTITUDE_M))
    for n, e in WAYPOINTS_M:
        lat, lon, _ = o.to_global(n, e, 0.0)
        items.append((m.MAV_CMD_NAV_WAYPOINT, lat, lon, ALTITUDE_M))
    lat, lon, _ = o.to_global(*WAYPOINTS_M[-1], 0.0)
    items.append((m.MAV_CMD_NAV_LAND, lat, lon, 0.0))
    return items


def _read_track(path: Path) -> list[tuple[float, float, float, float]]:
    with open(path, newline="") as f:
        return [(float(r["t_s"]), float(r["x_m"]), float(r["y_m"]), -float(r["z_m"])) for r in csv.DictReader(f)]


def _connect_gcs(port: int) -> Any:
    """Listen on ``port`` as the ground station until the daemon's heartbeat and the vehicle's position arrive."""
    from pymavlink import mavutil

    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    if gcs.wait_heartbeat(timeout=30) is None:
        raise RuntimeError("no heartbeat from the daemon")
    if gcs.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=30) is None:
        raise RuntimeError("no global position from the vehicle")
    time.sleep(1.0)  # as a person would: the vehicle has its GPS origin by now
    return gcs


def _upload_mission(gcs: Any, texts: list[str]) -> None:
    """Upload the mission item by item as the vehicle requests them; ``texts`` collects its STATUSTEXTs."""
    from pymavlink import mavutil

    mav = gcs.mav
    items = _mission_items(mavutil.mavlink)
    mav.mission_count_send(1, 1, len(items))
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        msg = gcs.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "STATUSTEXT"],
                             blocking=True, timeout=1.0)
        if msg is None:
            continue
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
            continue
        if msg.get_type() == "MISSION_ACK":
            if msg.type != mavutil.mavlink.MAV_MISSION_ACCEPTED:
                raise RuntimeError(f"mission refused ({msg.type}): {texts[-3:]}")
            break
        cmd, lat, lon, alt = items[msg.seq]
        mav.mission_item_int_send(1, 1, msg.seq, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1,
                                  0, 0, 0, float("nan"), round(lat * 1e7), round(lon * 1e7), alt)
    else:
        raise RuntimeError("mission upload timed out")


def _start_mission(gcs: Any, log: Any) -> None:
    """Set the cruise speed, arm and switch to MISSION."""
    from pymavlink import mavutil

    mav = gcs.mav
    mav.param_set_send(1, 1, b"MPC_XY_CRUISE", SPEED_M_S, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    time.sleep(1.0)
    mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    time.sleep(0.5)
    mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 157, 4, 4, 0, 0, 0, 0)
    log("gcs mission: armed, MISSION")


def _drain_reached(gcs: Any, reached: list[int]) -> None:
    """After the disarm: the MISSION_ITEM_REACHED still on its way (the last item reached)."""
    end = time.monotonic() + 1.0
    while (late := gcs.recv_match(type="MISSION_ITEM_REACHED", blocking=True,
                                  timeout=max(0.01, end - time.monotonic()))) is not None:
        if late.seq not in reached:
            reached.append(late.seq)


def _inject_halfway(gcs: Any, msg: Any, current: int, failures: dict[int, int],
                    injected: list[dict[str, Any]], log: Any) -> None:
    """Switch the leg's motor off once the vehicle (``msg``, LOCAL_POSITION_NED) is half way along leg ``current``."""
    from pymavlink import mavutil

    points = [(0.0, 0.0), *WAYPOINTS_M]
    a, b = points[current - 1], points[current]
    done = math.hypot(msg.x - a[0], msg.y - a[1]) / math.hypot(b[0] - a[0], b[1] - a[1])
    if done >= 0.5:
        motor = failures.pop(current)
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                  mavutil.mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavutil.mavlink.FAILURE_TYPE_OFF,
                                  motor, 0, 0, 0, 0)
        injected.append({"motor": motor, "leg": current, "north_m": round(msg.x, 2),
                         "east_m": round(msg.y, 2)})
        log(f"gcs mission: motor {motor} off on leg {current}")


def _follow_mission(gcs: Any, timeout_s: float, reached: list[int], injected: list[dict[str, Any]],
                    log: Any) -> None:
    """Watch the mission until the vehicle lands and disarms (or ``timeout_s``), injecting FAILURES on the way."""
    from pymavlink import mavutil

    failures = dict(FAILURES)
    current, armed_seen = 0, False
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = gcs.recv_match(blocking=True, timeout=1.0)
        if msg is None:
            continue
        kind = msg.get_type()
        if kind == "MISSION_ITEM_REACHED" and msg.seq not in reached:
            reached.append(msg.seq)
        elif kind == "MISSION_CURRENT":
            current = msg.seq
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if armed:
                armed_seen = True
            elif armed_seen:  # landed and disarmed
                _drain_reached(gcs, reached)
                break
        elif kind == "LOCAL_POSITION_NED" and current in failures:
            _inject_halfway(gcs, msg, current, failures, injected, log)
    else:
        log("gcs mission: timed out")


def _mission_summary(out_dir: Path, profile: str, codes: dict[str, int], reached: list[int],
                     injected: list[dict[str, Any]]) -> dict[str, Any]:
    """The trial's summary from the run's files, also written to ``mission_summary.json``."""
    truth = [json.loads(line) for line in (out_dir / "truth.jsonl").read_text().splitlines() if line.strip()]
    events = [json.loads(line) for line in (out_dir / "events.jsonl").read_text().splitlines() if line.strip()]
    stopped: dict[str, Any] = next((e for e in reversed(events) if e["kind"] == "stopped"), {})
    track = _read_track(out_dir / "state.csv")
    last = track[-1]
    wall = stopped.get("flight_wall_s") or 0.0
    summary = {
        "profile": profile, "exit_codes": codes,
        "crashed": any(r["kind"] == "crash" for r in truth),
        "items_reached": reached, "injected": injected,
        "isolated": [e["motor"] for e in events if e["kind"] == "fault_isolated"],
        "cross_track_m": cross_track(track),
        "landing_ned_m": [round(last[1], 3), round(last[2], 3), round(-last[3], 3)],
        "landing_error_m": round(math.hypot(last[1] - WAYPOINTS_M[-1][0], last[2] - WAYPOINTS_M[-1][1]), 3),
        "to_gcs_bytes": stopped.get("to_gcs_bytes"), "flight_wall_s": wall,
        "gcs_bytes_per_s": round(stopped["to_gcs_bytes"] / wall, 1) if wall else None,
        "gcs_rate_limited": stopped.get("gcs_rate_limited"),
        "sim_time_s": round(last[0], 3),
    }
    (out_dir / "mission_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def fly_mission(out_dir: Path, profile: str = "radio", timeout_s: float = 240.0,
                log=lambda line: print(line, file=sys.stderr, flush=True)) -> dict[str, Any]:
    """Fly the trial of the module docstring; the summary (also ``mission_summary.json``)."""
    os.environ["MAVLINK20"] = "1"

    out_dir.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    sitl = spawn("ftc-sitl", ftc_argv("sitl", "--realtime", "--listen", "udpin:127.0.0.1:0",
                                      "--log-dir", str(out_dir)), out_dir)
    procs = [sitl]
    reached: list[int] = []
    texts: list[str] = []
    injected: list[dict[str, Any]] = []
    try:
        vport = wait_for_listen_port(sitl)
        env = {"FTC_CONTROL": "gcs", "FTC_GCS_ALLOW_INJECT": "true", "FTC_GCS_PROFILE": profile}
        procs.append(spawn("ftc-run", ftc_argv("run", "--connect", f"udpout:127.0.0.1:{vport}", "--gcs",
                                               f"udpout:127.0.0.1:{port}", "--log-dir", str(out_dir)),
                           out_dir, env=env))
        gcs = _connect_gcs(port)
        _upload_mission(gcs, texts)
        _start_mission(gcs, log)
        _follow_mission(gcs, timeout_s, reached, injected, log)
        gcs.close()
    finally:
        codes = stop_all(procs)
    return _mission_summary(out_dir, profile, codes, reached, injected)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ftc_service.harness.gcs_mission", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="run directory (logs, mission_summary.json)")
    parser.add_argument("--profile", choices=("radio", "lan"), default="radio", help="GCS relay profile [radio]")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    args = parser.parse_args(argv)
    summary = fly_mission(Path(args.out), args.profile)
    print(json.dumps(summary, indent=None if args.json else 2))
    ok = not summary["crashed"] and len(summary["items_reached"]) == len(WAYPOINTS_M) + 2
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
