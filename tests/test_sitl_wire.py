"""The SITL endpoint's wire bytes: a scripted session (a ground station, a controller
and a stranger; commands, parameters, a fault, the parachute, lockstep and realtime,
unsigned and signed) sends exactly the bytes it sent before the endpoint was split into
parts and its framing moved into ftc_link (sha256 of every datagram with its address)."""

from __future__ import annotations

import hashlib

import pytest
from pymavlink.dialects.v20 import common as mav

from ftc_link.signing import Signer, passphrase_key
from sitl.endpoint import VehicleEndpoint
from sitl.plant import Plant, PlantConfig

pytestmark = pytest.mark.timeout(60)
KEY = passphrase_key("sitlword")
A = ("10.0.0.1", 5000)  # the controller
B = ("10.0.0.2", 6000)  # a ground station, a stranger
# (lockstep, signed) -> (datagrams sent, sha256), recorded before the split
SESSIONS = {
    (False, False): (353, "9c856451941c166bd6ee98bf12e4cdf9738e058891295b21460e8ba470732e8d"),
    (False, True): (353, "3bb296741ae9c184dba8b2d819767bc37cfd3f7b88a55286c094b00f7b6e3345"),
    (True, False): (351, "8093257106b45f667d3a26b42de595befe8ca864592af94920fd46ac940aee30"),
    (True, True): (351, "6b8ac7c75efd063788c52e408e26fb3cd2d420f4f07af67c5a775dc50fdf7fcc"),
}


class Port:
    def __init__(self) -> None:
        self.sent: list[tuple[tuple[str, int], bytes]] = []

    def sendto(self, data: bytes, addr: tuple[str, int]) -> int:
        self.sent.append((addr, bytes(data)))
        return len(data)

    def send(self, data: bytes) -> int:
        self.sent.append((("remote", 0), bytes(data)))
        return len(data)


def _session(lockstep: bool, key: bytes | None) -> tuple[VehicleEndpoint, Port]:
    t = [100.0]
    port = Port()
    plant = Plant("coax_octo_paper", PlantConfig(noise=False), seed=1)
    ep = VehicleEndpoint(plant, port, lockstep=lockstep, clock=lambda: t[0], peer_timeout_s=1.0,
                         log=lambda line: None, signing_key=key, allow_inject_all=True)
    if ep.port.packer.signer is not None:
        ep.port.packer.signer._clock = lambda: 1.7e9  # fixed signing timestamps
    insign = Signer(key) if key else None
    links = {s: mav.MAVLink(None, srcSystem=s[0], srcComponent=s[1]) for s in ((1, 191), (255, 190), (42, 7))}

    def send(src: tuple[int, int], msg: mav.MAVLink_message, addr: tuple[str, int] = A) -> None:
        link = links[src]
        buf = msg.pack(link)
        link.seq = (link.seq + 1) % 256
        ep.handle_datagram(insign.sign_packet(buf) if insign else buf, addr)

    d, g, x = links[(1, 191)], links[(255, 190)], links[(42, 7)]
    send((255, 190), g.heartbeat_encode(6, 8, 0, 0, 0), B)
    send((255, 190), g.param_request_list_encode(1, 1), B)
    for i in range(40):
        t[0] += 0.005
        send((1, 191), d.set_actuator_control_target_encode(0, 0, 1, 1, [0.4 + 0.001 * i] * 8))
        if not lockstep:
            ep.clock.realtime_steps(t[0])
        if i == 5:
            send((255, 190), g.command_long_encode(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 31, 20000,
                                                   0, 0, 0, 0, 0), B)
        if i == 7:
            send((1, 191), d.command_long_encode(1, 1, mav.MAV_CMD_INJECT_FAILURE, 0, 101, 1, 3, 0, 0.1, 0, 0))
        if i == 9:
            send((255, 190), g.command_long_encode(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 32, 0, 0, 0, 0, 0, 0), B)
            send((255, 190), g.param_set_encode(1, 1, b"SITL_ATT_HZ", 0.0, 9), B)
            send((255, 190), g.param_set_encode(1, 1, b"SITL_IMU_HZ", 10.0, 9), B)
            send((42, 7), x.set_actuator_control_target_encode(0, 0, 1, 1, [0.0] * 8), B)
        if i == 11:
            send((1, 191), d.command_long_encode(1, 1, mav.MAV_CMD_DO_PARACHUTE, 0, 2, 0, 0, 0, 0, 0, 0))
            send((255, 190), g.command_int_encode(1, 1, 0, 31000, 0, 0, 0, 0, 0, 0, 0, 0, 0), B)
            send((255, 190), g.param_request_read_encode(1, 1, b"SITL_TIME_S", -1), B)
    if not lockstep:
        for _ in range(30):
            t[0] += 0.05
            ep._housekeeping(t[0])
    return ep, port


@pytest.mark.parametrize("lockstep,signed", sorted(SESSIONS))
def test_the_sitl_sends_the_same_bytes_as_before(lockstep: bool, signed: bool):
    ep, port = _session(lockstep, KEY if signed else None)
    h = hashlib.sha256()
    for addr, data in port.sent:
        h.update(repr(addr).encode())
        h.update(data)
    assert (len(port.sent), h.hexdigest()) == SESSIONS[(lockstep, signed)]
    # every packet is sequence 0 (the SITL has never numbered its packets), from 1/1
    assert {(d[4], d[5], d[6]) for _, d in port.sent} == {(0, 1, 1)}
    assert ep.counters["motor_commands"] == 40 and ep.counters["faults_accepted"] == 1
