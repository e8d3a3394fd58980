"""Ground-station control through the daemon, in process: the memory transport, a manual
clock and the SITL plant behind the vehicle link (the helpers of test_daemon_loop).

The daemon speaks as the vehicle's autopilot on the GCS link: PX4-encoded HEARTBEAT,
commands answered with ACKs and reasons. Every command with a bad argument is DENIED with
a STATUSTEXT while the vehicle keeps flying (the plant's true altitude says so); NaN is
honoured where MAVLink defines it.
"""

from __future__ import annotations

import asyncio
import math

import pytest
from pymavlink.dialects.v20 import common as M

from ftc_link.geo import DEFAULT_ORIGIN
from ftc_service.runtime.codec import statustext_chunks
from ftc_service.runtime.daemon import DaemonOptions
from ftc_service.gcs.modes import GcsMode, encode_px4
from ftc_link.transport import memory_pair
from test_daemon_loop import PERIOD_S, drain, start

pytestmark = pytest.mark.timeout(120)
NAN = float("nan")
INF = float("inf")


class Ground:
    """The ground station's end of the GCS link."""

    def __init__(self, link) -> None:
        self.link = link
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.seen: list = []

    async def send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        await self.link.send(buf)

    def take(self) -> list:
        new = drain(self.link)
        self.seen += new
        return new


def texts_of(msgs) -> list[str]:
    """The STATUSTEXTs of ``msgs``, MAVLink 2 chunks joined by their id."""
    out: list[str] = []
    parts: dict[int, list[str]] = {}
    for m in msgs:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.id == 0:
            out.append(m.text)
        else:
            parts.setdefault(m.id, []).append(m.text)
    return out + ["".join(p) for p in parts.values()]


async def fly(vehicle, clock, periods: int) -> None:
    for _ in range(periods):
        await vehicle.fly(1)
        await clock.advance(PERIOD_S)


async def command(ground, vehicle, clock, cmd: int, *params: float, int_frame: int | None = None,
                  xyz=(0, 0, 0.0)):
    """Send a COMMAND_LONG (or COMMAND_INT in ``int_frame``), fly a little, return the
    result of its ACK and the STATUSTEXTs that came with it."""
    p = list(params) + [0.0] * (7 - len(params))
    if int_frame is None:
        await ground.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
    else:
        await ground.send(M.MAVLink_command_int_message(1, 1, int_frame, cmd, 0, 0, *p[:4], *xyz))
    await fly(vehicle, clock, 4)
    got = ground.take()
    acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == cmd]
    texts = texts_of(got)
    assert len(acks) == 1, (cmd, [m.get_type() for m in got])
    assert (acks[0].get_srcSystem(), acks[0].get_srcComponent()) == (1, 1)
    return acks[0].result, texts


def test_ground_station_commands_with_bad_arguments_are_denied_and_the_vehicle_flies_on(tmp_path):
    gcs_ours, gcs_theirs = memory_pair()
    ground = Ground(gcs_theirs)
    alts: list[float] = []

    async def main():
        opts = DaemonOptions(control="gcs", gcs_allow_inject=True)
        daemon, task, vehicle, clock = await start(tmp_path, opts, gcs=gcs_ours)
        o = DEFAULT_ORIGIN
        vehicle.link.send_nowait(vehicle.mav.gps_global_origin_encode(
            round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), round(o.alt_m * 1e3)).pack(vehicle.mav))
        await fly(vehicle, clock, 240)
        hb = [m for m in ground.take() if m.get_type() == "HEARTBEAT"]
        assert hb and all((m.get_srcSystem(), m.get_srcComponent()) == (1, 1) for m in hb)  # only ours
        assert hb[-1].autopilot == M.MAV_AUTOPILOT_PX4 and hb[-1].type == M.MAV_TYPE_OCTOROTOR
        assert hb[-1].custom_mode == encode_px4(GcsMode.STANDBY) and not hb[-1].base_mode & 128
        # on the ground: no take-off unarmed, an unknown mode, a bad arm flag
        r, t = await command(ground, vehicle, clock, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 2.0)
        assert r == M.MAV_RESULT_DENIED and any("not armed" in x for x in t)
        r, t = await command(ground, vehicle, clock, M.MAV_CMD_COMPONENT_ARM_DISARM, NAN)
        assert r == M.MAV_RESULT_DENIED and t
        assert (await command(ground, vehicle, clock, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))[0] == M.MAV_RESULT_ACCEPTED
        # NaN altitude: the default take-off altitude (MIS_TAKEOFF_ALT, 2.5 m)
        r, _ = await command(ground, vehicle, clock, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
        assert r == M.MAV_RESULT_ACCEPTED
        for _ in range(12):
            await fly(vehicle, clock, 100)
            alts.append(-float(vehicle.plant.truth.pos_ned_m[2]))
        assert alts[-1] == pytest.approx(2.5, abs=0.15) and daemon.gcs_server.pilot.mode is GcsMode.HOLD
        hb = [m for m in ground.take() if m.get_type() == "HEARTBEAT"]
        assert hb[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb[-1].custom_mode == encode_px4(GcsMode.HOLD)

        far_lat = o.lat_deg + math.degrees(500.0 / 6378137.0)  # 500 m north: beyond the 100 m geofence
        bad = [
            (M.MAV_CMD_COMPONENT_ARM_DISARM, (0,), None, "in flight"),       # disarm in flight, not forced
            (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, NAN, NAN, NAN, INF), None, "not a number"),
            (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, NAN, NAN, NAN, 3.0), None, "already flying"),
            (M.MAV_CMD_DO_SET_MODE, (1, 1, 0), None, "MANUAL"),              # a mode not flown here
            (M.MAV_CMD_DO_SET_MODE, (NAN, 4, 3), None, "not a mode"),
            (M.MAV_CMD_DO_SET_MODE, (29, 4, 4), None, "no mission"),         # MISSION, none loaded
            (M.MAV_CMD_DO_REPOSITION, (-1, 0, 0, NAN), M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, "geofence"),
            (M.MAV_CMD_DO_REPOSITION, (-1, 0, 0, NAN, NAN, NAN, 600.0), None, "GF_MAX_VER_DIST"),
            (M.MAV_CMD_DO_REPOSITION, (-1, 0, 0, NAN, INF, 8.5, 490.0), None, "not a number"),
            (M.MAV_CMD_DO_REPOSITION, (50.0, 0, 0, NAN, NAN, NAN, 490.0), None, "speed"),
            (M.MAV_CMD_REQUEST_MESSAGE, (NAN,), None, "message id"),
        ]
        for cmd, params, frame, why in bad:
            xyz = (round(far_lat * 1e7), round(o.lon_deg * 1e7), 3.0)
            r, t = await command(ground, vehicle, clock, cmd, *params, int_frame=frame, xyz=xyz)
            assert r == M.MAV_RESULT_DENIED and any(why in x and "denied" in x for x in t), (cmd, params, t)
            alts.append(-float(vehicle.plant.truth.pos_ned_m[2]))
        assert (await command(ground, vehicle, clock, M.MAV_CMD_DO_FLIGHTTERMINATION, 1))[0] == \
            M.MAV_RESULT_UNSUPPORTED
        # a setpoint with NaN where it is used: refused with a text
        mask = 0b0000_1111_1111_1000
        await ground.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, NAN, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0))
        await fly(vehicle, clock, 4)
        assert any("setpoint refused" in x for x in texts_of(ground.take()))
        # a mission with a waypoint beyond the geofence: MISSION_ACK DENIED and why
        await ground.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
        await fly(vehicle, clock, 2)
        await ground.send(M.MAVLink_mission_item_int_message(
            1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, NAN,
            round(far_lat * 1e7), round(o.lon_deg * 1e7), 3.0, 0))
        await fly(vehicle, clock, 4)
        got = ground.take()
        assert [m.type for m in got if m.get_type() == "MISSION_ACK"] == [M.MAV_MISSION_DENIED]
        assert any("geofence" in x for x in texts_of(got))
        # NaN honoured: DO_REPOSITION with NaN position keeps it and climbs to 3.5 m (AMSL given)
        r, _ = await command(ground, vehicle, clock, M.MAV_CMD_DO_REPOSITION, NAN, 0, 0, NAN, NAN, NAN,
                             o.alt_m + 3.5)
        assert r == M.MAV_RESULT_ACCEPTED
        await fly(vehicle, clock, 1200)
        truth = vehicle.plant.truth
        alts.append(-float(truth.pos_ned_m[2]))
        assert alts[-1] == pytest.approx(3.5, abs=0.15) and math.hypot(*truth.pos_ned_m[:2]) < 0.3
        # parameters: list, a refused set (the reason, the old value back), one applied to the core
        await ground.send(M.MAVLink_param_request_list_message(1, 1))
        await fly(vehicle, clock, 2)
        values = {m.param_id: m for m in ground.take() if m.get_type() == "PARAM_VALUE"}
        assert {"MIS_TAKEOFF_ALT", "GF_MAX_HOR_DIST", "FTC_TEL_TMO", "FTC_ISO_HOLDOFF"} <= set(values)
        assert all(m.param_count == len(values) for m in values.values())
        await ground.send(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 1000.0, M.MAV_PARAM_TYPE_REAL32))
        await ground.send(M.MAVLink_param_set_message(1, 1, b"FTC_ISO_HOLDOFF", 0.75, M.MAV_PARAM_TYPE_REAL32))
        # to every component of the system (MAV_COMP_ID_ALL, as the hold-out's ground station sent it)
        await ground.send(M.MAVLink_param_set_message(1, 0, b"FTC_ISO_PERSIST", 1e30, M.MAV_PARAM_TYPE_REAL32))
        await fly(vehicle, clock, 2)
        got = ground.take()
        back = {m.param_id: m.param_value for m in got if m.get_type() == "PARAM_VALUE"}
        # out of range: refused with the range; a detector parameter in flight: refused (land first)
        assert back == {"MIS_TAKEOFF_ALT": 2.5, "FTC_ISO_HOLDOFF": 0.5, "FTC_ISO_PERSIST": 2.0}, back
        assert any("FTC_ISO_PERSIST" in x and "[1, 200]" in x for x in texts_of(got)), texts_of(got)
        assert any("MIS_TAKEOFF_ALT" in x and "[0.5, 100]" in x for x in texts_of(got))
        assert any("FTC_ISO_HOLDOFF" in x and "not in flight" in x for x in texts_of(got))
        assert daemon.core.detector.config.holdoff_s == 0.5 == daemon.core.detector.isolator.config.holdoff_s
        # PING, FTP (NAK, so a ground station falls back at once), AUTOPILOT_VERSION on request
        await ground.send(M.MAVLink_ping_message(123456, 7, 0, 0))
        await ground.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, [0] * 251))
        r, _ = await command(ground, vehicle, clock, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        got = ground.seen[-40:]
        assert r == M.MAV_RESULT_ACCEPTED
        ping = [m for m in got if m.get_type() == "PING"]
        assert ping and (ping[0].time_usec, ping[0].seq, ping[0].target_system) == (123456, 7, 255)
        ftp = [m for m in got if m.get_type() == "FILE_TRANSFER_PROTOCOL"]
        assert ftp and ftp[0].payload[3] == 129  # NAK
        assert any(m.get_type() == "AUTOPILOT_VERSION" for m in got)
        # land: the vehicle disarms by itself on the ground
        assert (await command(ground, vehicle, clock, M.MAV_CMD_NAV_LAND))[0] == M.MAV_RESULT_ACCEPTED
        await fly(vehicle, clock, 3000)
        assert not daemon.gcs_server.pilot.armed and daemon.gcs_server.pilot.mode is GcsMode.STANDBY
        ext = [m for m in ground.take() if m.get_type() == "EXTENDED_SYS_STATE"]
        assert ext[-1].landed_state == M.MAV_LANDED_STATE_ON_GROUND
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return vehicle

    vehicle = asyncio.run(main())
    assert min(alts[12:-1]) > 2.2  # flying on through every refused command
    # one component, one sequence: the relayed telemetry and the daemon's own packets as 1/1
    bufs = [bytes(m.get_msgbuf()) for m in ground.seen]  # the header (pymavlink's unknown ids have no ids)
    seqs = [b[4] for b in bufs if (b[5], b[6]) == (1, 1)]
    assert len(seqs) > 1000 and all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))
    assert not vehicle.plant.crashed


def test_long_statustexts_go_in_mavlink2_chunks():
    text = "FTC: motor 1 failed, mixer {1,2,3,4,5,6,7,8} active: emergency descent now"
    chunks = statustext_chunks(text, M.MAV_SEVERITY_CRITICAL, 9)
    assert [c.chunk_seq for c in chunks] == [0, 1] and {c.id for c in chunks} == {9}
    parser = M.MAVLink(None)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    got = [parser.parse_char(c.pack(mav)) for c in chunks]
    assert "".join(g.text for g in got) == text
    exact = statustext_chunks("x" * 50, 6, 1)
    assert len(exact) == 1 and exact[0].id == 0  # one whole message: no chunking
    assert [len(c.text) for c in statustext_chunks("y" * 100, 6, 2)] == [50, 50, 0]  # ends with an empty one


def test_the_daemons_parameters_on_the_vehicle_link_as_1_191(tmp_path):
    # a ground station routed through the vehicle's autopilot (system 255) asks the daemon
    async def main():
        daemon, task, vehicle, clock = await start(tmp_path, DaemonOptions())
        routed = M.MAVLink(None, srcSystem=255, srcComponent=190)
        vehicle.link.send_nowait(routed.param_request_list_encode(1, 191).pack(routed))
        vehicle.link.send_nowait(routed.param_set_encode(1, 191, b"FTC_TEL_TMO", 0.0, 9).pack(routed))
        vehicle.link.send_nowait(routed.param_set_encode(1, 191, b"FTC_TEL_TMO", 0.3, 9).pack(routed))
        await fly(vehicle, clock, 10)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon, vehicle

    daemon, vehicle = asyncio.run(main())
    values = [m for m in vehicle.received if m.get_type() == "PARAM_VALUE"]
    assert values and all((m.get_srcSystem(), m.get_srcComponent()) == (1, 191) for m in values)
    assert {"MIS_TAKEOFF_ALT", "FTC_TEL_TMO", "FTC_ISO_HOLDOFF"} <= {m.param_id for m in values}
    assert [m.param_value for m in values if m.param_id == "FTC_TEL_TMO"][-2:] == [pytest.approx(0.5),
                                                                                 pytest.approx(0.3)]
    assert daemon.options.telemetry_timeout_s == pytest.approx(0.3)
    assert daemon.summary()["vehicle_foreign"] == 0


def test_the_daemon_takes_rpm_from_esc_telemetry_when_the_vehicle_sends_no_esc_status(tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as apm

    from test_daemon_loop import ScriptedVehicle

    class ArduPilotEscVehicle(ScriptedVehicle):
        """The scripted vehicle, its rpm in ESC_TELEMETRY_1_TO_4 / 5_TO_8 instead of ESC_STATUS."""

        def frame(self) -> bytes:
            esc_due = self.k % 2 == 0
            rpm = [max(0, round(float(r))) for r in self.plant.sense().rpm]
            out = super().frame()
            if esc_due:  # drop the two ESC_STATUS packets, put ESC_TELEMETRY first instead
                parser = M.MAVLink(None)
                parser.robust_parsing = True
                kept = [m.get_msgbuf() for m in parser.parse_buffer(out) or [] if m.get_msgId() != -1
                        and not m.get_type().startswith("UNKNOWN")]
                z = [0] * 4
                tel = [apm.MAVLink_esc_telemetry_1_to_4_message(z, z, z, z, rpm[:4], z).pack(self.mav),
                       apm.MAVLink_esc_telemetry_5_to_8_message(z, z, z, z, rpm[4:], z).pack(self.mav)]
                out = b"".join(tel + [bytes(b) for b in kept])
            return out

    async def main():
        ours, theirs = memory_pair()
        from ftc_service.runtime.clock import ManualClock
        from ftc_service.runtime.daemon import Daemon
        from test_daemon_loop import new_core

        clock = ManualClock()
        daemon = Daemon(new_core(), ours, DaemonOptions(), clock=clock, log_dir=tmp_path, log=lambda line: None)
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(0)
        vehicle = ArduPilotEscVehicle(theirs)
        await asyncio.wait_for(theirs.recv(), 5.0)
        vehicle.plant.schedule_fault(3.0, 6, "off")
        await vehicle.fly(800)
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return daemon

    daemon = asyncio.run(main())
    from ftc_service.control.events import read_events
    iso = [e for e in read_events(tmp_path / "events.jsonl") if e["kind"] == "fault_isolated"]
    assert [(e["motor"], e["source"]) for e in iso] == [(6, "esc")]  # the ESC channel saw the rpm
    assert daemon.summary()["vehicle_malformed"] == 0


def test_velocity_and_position_setpoints_then_rtl_fly_the_real_controller(tmp_path):
    gcs_ours, gcs_theirs = memory_pair()
    ground = Ground(gcs_theirs)
    seen: dict = {}

    async def main():
        daemon, task, vehicle, clock = await start(tmp_path, DaemonOptions(control="gcs"), gcs=gcs_ours)
        o = DEFAULT_ORIGIN
        vehicle.link.send_nowait(vehicle.mav.gps_global_origin_encode(
            round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), round(o.alt_m * 1e3)).pack(vehicle.mav))
        await fly(vehicle, clock, 100)
        assert (await command(ground, vehicle, clock, M.MAV_CMD_COMPONENT_ARM_DISARM, 1))[0] == M.MAV_RESULT_ACCEPTED
        assert (await command(ground, vehicle, clock, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 2.0))[0] == \
            M.MAV_RESULT_ACCEPTED
        await fly(vehicle, clock, 1100)
        start_n = float(vehicle.plant.truth.pos_ned_m[0])
        vel_mask = 0b0000_1111_1100_0111  # velocity only
        for _ in range(10):  # 1 m/s north for 2 s, at 5 Hz
            await ground.send(M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, vel_mask, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0))
            await fly(vehicle, clock, 40)
        seen["mode_velocity"] = daemon.gcs_server.pilot.mode
        await fly(vehicle, clock, 600)  # setpoints stopped: it holds after 1 s
        seen["mode_after"] = daemon.gcs_server.pilot.mode
        seen["moved_n"] = float(vehicle.plant.truth.pos_ned_m[0]) - start_n
        lat, lon, _ = o.to_global(0.0, 3.0, 0.0)
        pos_mask = 0b0000_1111_1111_1000  # position only
        await ground.send(M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, pos_mask, round(lat * 1e7), round(lon * 1e7), 2.0,
            0, 0, 0, 0, 0, 0, 0, 0))
        await fly(vehicle, clock, 1000)
        seen["east"] = vehicle.plant.truth.pos_ned_m.copy()
        assert (await command(ground, vehicle, clock, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))[0] == M.MAV_RESULT_ACCEPTED
        seen["rtl_max_alt"] = 0.0
        for _ in range(40):
            await fly(vehicle, clock, 100)
            seen["rtl_max_alt"] = max(seen["rtl_max_alt"], -float(vehicle.plant.truth.pos_ned_m[2]))
            if not daemon.gcs_server.pilot.armed:
                break
        seen["end"] = vehicle.plant.truth.pos_ned_m.copy()
        seen["armed"] = daemon.gcs_server.pilot.armed
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return vehicle

    vehicle = asyncio.run(main())
    assert seen["mode_velocity"] is GcsMode.GUIDED and seen["mode_after"] is GcsMode.HOLD
    assert 1.2 < seen["moved_n"] < 3.5  # 1 m/s for 2 s (and the stop)
    assert seen["east"][1] == pytest.approx(3.0, abs=0.3) and -seen["east"][2] == pytest.approx(2.0, abs=0.2)
    assert seen["rtl_max_alt"] == pytest.approx(5.0, abs=0.3)  # RTL_RETURN_ALT
    assert math.hypot(*seen["end"][:2]) < 0.5 and -seen["end"][2] < 0.1 and not seen["armed"]
    assert not vehicle.plant.crashed


def test_the_gcs_server_finds_its_version_at_its_first_use_once():
    """The daemon hands the server a function for its version (importlib.metadata: 20 ms,
    not before the first command); it is called at the first use only, and once."""
    from ftc_link.params import ParamTable
    from ftc_service.gcs.server import GcsServer, software_version

    calls = []

    def version() -> str:
        calls.append(1)
        return "1.2.3"

    server = GcsServer((1, 191), False, None, ParamTable([]), lambda b: None, lambda: None,  # type: ignore[arg-type]
                       lambda b: None, version)
    assert calls == []
    msg = server._autopilot_version()
    assert (msg.flight_sw_version, bytes(msg.flight_custom_version)) == (software_version("1.2.3"), b"1.2.3\0\0\0")
    assert server.version == "1.2.3" and calls == [1]
    assert GcsServer((1, 191), False, None, ParamTable([]), lambda b: None, lambda: None,  # type: ignore[arg-type]
                     lambda b: None, "0.9.1").version == "0.9.1"
