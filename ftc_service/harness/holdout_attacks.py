"""The attacks of issue 21's hold-out, as functions a rig calls while the daemon hovers.

Shared by ``ftc bench holdout`` (old and new code side by side) and the end-to-end
tests (tests/test_e2e_link_identity.py, tests/test_e2e_host.py), so both send the same
datagrams. Each attack sends from this process on loopback and returns what it sent or
what it heard; none reads the daemon's or the SITL's logs (the bench does).

- :func:`spoof_attitude`: ATTITUDE with roll + 0.3 rad at 200 Hz to the daemon's vehicle
  port, from system 1 component 154 and with the vehicle's own ids 1/1 from another
  address (or, ``mavlink1``, as MAVLink 1 frames from ids 1/1);
- :func:`gcs_fuzz_flood`: the fuzz of ``ftc bench fuzz --targets gcs`` from 8 sockets;
- :func:`heartbeat_flood`: GCS HEARTBEATs at a given rate from one socket;
- :class:`Gcs`: a ground station on the daemon's GCS port (parameter sets, mission
  uploads, STATUSTEXTs heard);
- :func:`command_gaps_s`: pauses between the daemon's motor commands in its flight.tlog.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["Gcs", "command_gaps_s", "gcs_fuzz_flood", "heartbeat_flood", "spoof_attitude"]

SPOOF_ROLL_RAD = 0.3


def spoof_attitude(ports: dict[str, int], t0: float, attack_s: float, mavlink1: bool = False) -> dict[str, int]:
    """ATTITUDE (roll + 0.3 rad, stamped on the vehicle's clock ``t0``) at 200 Hz for
    ``attack_s`` to the vehicle port: from 1/154 and from 1/1 on another socket; with
    ``mavlink1`` one stream of MAVLink 1 frames from 1/1 instead. Datagrams sent by stream."""
    from pymavlink.dialects.v20 import common as mav

    at = ("127.0.0.1", ports["vehicle"])
    links = ({"mavlink1": mav.MAVLink(None, srcSystem=1, srcComponent=1)} if mavlink1 else
             {"component": mav.MAVLink(None, srcSystem=1, srcComponent=154),
              "address": mav.MAVLink(None, srcSystem=1, srcComponent=1)})
    for link in links.values():
        link.WIRE_PROTOCOL_VERSION = "1.0" if mavlink1 else "2.0"
    socks = {k: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for k in links}
    sent = dict.fromkeys(links, 0)
    try:
        end = time.monotonic() + attack_s
        while (now := time.monotonic()) < end:
            t_ms = round((now - t0) * 1e3)
            for k, link in links.items():
                msg = link.attitude_encode(t_ms, SPOOF_ROLL_RAD, 0.0, 0.0, 0.0, 0.0, 0.0)
                socks[k].sendto(msg.pack(link, force_mavlink1=mavlink1), at)
                sent[k] += 1
            time.sleep(0.005)
    finally:
        for s in socks.values():
            s.close()
    return sent


def gcs_fuzz_flood(ports: dict[str, int], attack_s: float, rate_per_s: float = 4000.0,
                   sources: int = 8, seed: int = 1) -> dict[str, int]:
    """Seeded fuzz (:func:`fuzz_data.make_datagrams` of the GCS target) to the GCS port at
    ``rate_per_s`` in all, split over ``sources`` sockets, for ``attack_s``."""
    from ftc_service.harness.fuzz_data import Target, make_datagrams
    from sitl.bench import send_at_rate

    n = int(rate_per_s * attack_s * 1.2) + sources
    datagrams = make_datagrams(Target.GCS, seed, n, n // 10, None).datagrams
    stop, threads = threading.Event(), []
    sent: dict[str, int] = {}
    for i in range(sources):
        th = threading.Thread(target=send_at_rate, args=(("127.0.0.1", ports["gcs"]), datagrams[i::sources],
                                                         rate_per_s / sources, stop, sent, f"s{i}"), daemon=True)
        th.start()
        threads.append(th)
    time.sleep(attack_s)
    stop.set()
    for th in threads:
        th.join(2.0)
    return {"flood": sum(sent.values())}


def heartbeat_flood(ports: dict[str, int], attack_s: float, rate_per_s: float = 6000.0) -> dict[str, int]:
    """GCS HEARTBEATs (255/190, sequence counting) at ``rate_per_s`` to the GCS port for ``attack_s``."""
    from pymavlink.dialects.v20 import common as mav

    from ftc_link.framing import pack_next
    from sitl.bench import send_at_rate

    link = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    beat = link.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
    datagrams = [pack_next(link, beat) for _ in range(256)]  # one of each sequence number
    stop, sent = threading.Event(), dict[str, int]()
    th = threading.Thread(target=send_at_rate, args=(("127.0.0.1", ports["gcs"]), datagrams, rate_per_s, stop,
                                                     sent, "heartbeats"), kwargs={"repeat": True}, daemon=True)
    th.start()
    time.sleep(attack_s)
    stop.set()
    th.join(2.0)
    return {"flood": sum(sent.values())}


class Gcs:
    """A ground station (255/190) on the daemon's ``udpin`` GCS port, one request at a time.

    Every message heard is kept in :attr:`heard` (type, text for STATUSTEXT) so the
    bench can count what the daemon said over the whole flight.
    """

    def __init__(self, port: int) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                               source_component=190)
        self.statustexts: list[tuple[float, str]] = []

    def beat(self) -> None:
        m = self.mavutil.mavlink
        self.conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)

    def recv(self, types: list[str], timeout_s: float) -> Any:
        """The next message of one of ``types`` within ``timeout_s`` (None); STATUSTEXTs are kept."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                self.statustexts.append((time.monotonic(), msg.text))
            if kind in types:
                return msg
        return None

    def drain(self, budget_s: float = 1.0) -> int:
        """Read what queued while nobody listened (STATUSTEXTs kept), at most ``budget_s``;
        the count. The daemon streams telemetry to the GCS: seconds of it unread fill the
        socket's receive buffer, and the kernel then drops the answer to the next request
        (an in-air PARAM_SET 5 s after the last one went unanswered so, in both trees)."""
        end, n = time.monotonic() + budget_s, 0
        while time.monotonic() < end:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                break
            n += 1
            if msg.get_type() == "STATUSTEXT":
                self.statustexts.append((time.monotonic(), msg.text))
        return n

    def listen(self, seconds: float) -> None:
        """Hear (and keep STATUSTEXTs) for ``seconds``, with a HEARTBEAT each second."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.beat()
            self.recv([], min(1.0, max(0.0, end - time.monotonic())))

    def param_set(self, name: str, value: float) -> dict[str, Any]:
        """PARAM_SET ``name`` to ``value``: the PARAM_VALUE answered (None if none in 2 s),
        whether it equals what was asked, and the STATUSTEXTs heard meanwhile."""
        self.drain()
        n0 = len(self.statustexts)
        self.conn.mav.param_set_send(1, 0, name.encode(), value, self.mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        deadline = time.monotonic() + 2.0
        answer = None
        while answer is None and time.monotonic() < deadline:
            msg = self.recv(["PARAM_VALUE"], deadline - time.monotonic())
            if msg is not None and msg.param_id == name:
                answer = msg.param_value
        texts = [t for _, t in self.statustexts[n0:]]
        taken = answer is not None and (answer == value or (math.isfinite(value) and math.isfinite(answer)
                                                              and abs(answer - value) <= 1e-6 * max(1.0, abs(value))))
        return {"name": name, "value": value, "answer": answer, "accepted": bool(taken), "statustexts": texts}

    def command(self, cmd: int, *params: float) -> int | None:
        """COMMAND_LONG ``cmd`` with up to 7 params (the rest 0); its COMMAND_ACK result (None: none in 2 s)."""
        p = [*params, *[0.0] * (7 - len(params))]
        self.drain()
        self.conn.mav.command_long_send(1, 0, cmd, 0, *p)
        end = time.monotonic() + 2.0
        while (left := end - time.monotonic()) > 0:
            ack = self.recv(["COMMAND_ACK"], left)
            if ack is not None and ack.command == cmd:
                return int(ack.result)
        return None

    def mode_changes(self, settle_s: float = 1.5) -> dict[str, Any]:
        """A flight from the ground station, as MAVSDK flies one: arm, NAV_TAKEOFF to 1 m,
        then DO_REPOSITION to where the vehicle is (GUIDED) and DO_SET_MODE AUTO.LOITER
        (HOLD). The answers, the STATUSTEXTs naming a mode, and how many of those repeat
        the mode of the text before (one change told twice)."""
        m, nan = self.mavutil.mavlink, float("nan")
        n0, acks = len(self.statustexts), []
        acks.append(self.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
        acks.append(self.command(m.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, nan, nan, nan, 1.0))
        self.listen(3.5)  # the climb to 1 m, then the hold
        acks.append(self.command(m.MAV_CMD_DO_REPOSITION, -1.0, 0.0, 0.0, nan, nan, nan, nan))
        self.listen(settle_s)
        acks.append(self.command(m.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 3.0))
        self.listen(settle_s)
        texts = [t for _, t in self.statustexts[n0:] if "mode " in t.lower() and "denied" not in t.lower()]
        alias = {"hover": "hold"}  # the core's phase "hover" is the ground station's HOLD
        named = [alias.get(n, n) for n in (t.lower().rsplit("mode ", 1)[-1].strip() for t in texts)]
        return {"acks": acks, "mode_statustexts": texts,
                "repeated": sum(a == b for a, b in zip(named, named[1:]))}

    def mission_wrong_sequence(self, seconds: float) -> dict[str, int]:
        """MISSION_COUNT 2, then every request answered with the item after the one asked
        for, for ``seconds``: requests heard and NAKs (MISSION_ACK not accepted)."""
        m = self.mavutil.mavlink
        self.conn.mav.mission_count_send(1, 0, 2)
        requests = naks = 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = self.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], end - time.monotonic())
            if msg is None:
                break
            if msg.get_type() == "MISSION_ACK":
                naks += msg.type != m.MAV_MISSION_ACCEPTED
                continue
            requests += 1
            self._item(msg.seq + 1, m.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 1.0)
        return {"requests": requests, "naks": naks}

    def mission_with_speed(self) -> dict[str, Any]:
        """Upload take-off, DO_CHANGE_SPEED 2 m/s and a waypoint, as MAVSDK's
        ``upload_mission`` with a speed does; the MISSION_ACK's type (None: none in 5 s)."""
        from ftc_link.geo import DEFAULT_ORIGIN

        m = self.mavutil.mavlink
        lat, lon, _ = DEFAULT_ORIGIN.to_global(2.0, 0.0, 0.0)
        items = [(m.MAV_CMD_NAV_TAKEOFF, lat, lon, 1.0), (m.MAV_CMD_DO_CHANGE_SPEED, 0.0, 0.0, 0.0),
                 (m.MAV_CMD_NAV_WAYPOINT, lat, lon, 1.0)]
        self.conn.mav.mission_count_send(1, 0, len(items))
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            msg = self.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], end - time.monotonic())
            if msg is None:
                break
            if msg.get_type() == "MISSION_ACK":
                return {"ack": int(msg.type), "accepted": msg.type == m.MAV_MISSION_ACCEPTED}
            if 0 <= msg.seq < len(items):
                self._item(msg.seq, *items[msg.seq])
        return {"ack": None, "accepted": False}

    def _item(self, seq: int, cmd: int, lat: float, lon: float, alt: float) -> None:
        m = self.mavutil.mavlink
        speed = (1.0, 2.0, -1.0, 0.0) if cmd == m.MAV_CMD_DO_CHANGE_SPEED else (0.0, 0.0, 0.0, float("nan"))
        self.conn.mav.mission_item_int_send(1, 0, seq, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1, *speed,
                                            round(lat * 1e7), round(lon * 1e7), alt)

    def close(self) -> None:
        self.conn.close()


def command_gaps_s(tlog: Path) -> list[tuple[float, float]]:
    """(wall gap s, vehicle time) of every pause longer than 0.1 s between two motor commands."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    gaps, prev = [], None
    while (m := log.recv_match(type="SET_ACTUATOR_CONTROL_TARGET")) is not None:
        if prev is not None and m._timestamp - prev > 0.1:
            gaps.append((round(m._timestamp - prev, 3), round(m.time_usec / 1e6, 3)))
        prev = m._timestamp
    return gaps
