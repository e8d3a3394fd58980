"""The SITL endpoint on a memory port with a manual clock: one controller at a time,
stream starvation refused, unknown ids malformed, the lockstep flag, signing."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mav

from ftc_link.framing import FrameParser, LinkStats
from ftc_link.signing import Signer, Verifier, passphrase_key
from sitl.endpoint import LOCKSTEP_FLAG, VehicleEndpoint
from sitl.plant import Plant, PlantConfig

pytestmark = pytest.mark.timeout(30)
HOVER = 0.4
KEY = passphrase_key("sitlword")
A = ("10.0.0.1", 5000)  # the daemon's address
B = ("10.0.0.2", 6000)  # a third process


class MemoryPort:
    """Stands in for the SITL's socket: records what it sends, per address."""

    def __init__(self) -> None:
        self.sent: list[tuple[tuple[str, int], bytes]] = []

    def sendto(self, data: bytes, addr) -> None:
        self.sent.append((addr, bytes(data)))

    def send(self, data: bytes) -> None:
        self.sent.append((("remote", 0), bytes(data)))

    def to(self, addr, key: bytes | None = None) -> list:
        parser = FrameParser(LinkStats(), Verifier(KEY) if key else None)
        return [m for a, d in self.sent if a == addr for m in parser.parse(d)]


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def make(lockstep: bool = True, **kw):
    port, clock = MemoryPort(), Clock()
    plant = Plant("coax_octo_paper", PlantConfig(noise=False), seed=1)
    ep = VehicleEndpoint(plant, port, lockstep=lockstep, clock=clock, peer_timeout_s=1.0,
                         log=lambda line: None, **kw)
    return ep, port, clock


def sender(system: int, component: int = 1) -> mav.MAVLink:
    return mav.MAVLink(None, srcSystem=system, srcComponent=component)


def command(link: mav.MAVLink, controls=(HOVER,) * 8, hil: bool = False) -> bytes:
    if hil:
        return link.hil_actuator_controls_encode(0, [*controls, *[0.0] * 8], 0, 0).pack(link)
    return link.set_actuator_control_target_encode(0, 0, 1, 1, list(controls)).pack(link)


def test_motor_commands_come_from_one_controller_until_it_falls_silent():
    ep, port, clock = make()
    daemon, intruder = sender(1, 191), sender(42, 7)
    ep.handle_datagram(command(daemon), A)
    assert ep.controller == (1, 191) and ep.plant.t_s == pytest.approx(0.005)
    for hil in (False, True):  # zeros from anyone else, either message, any system id
        for _ in range(20):
            ep.handle_datagram(command(intruder, (0.0,) * 8, hil), B)
    ep.handle_datagram(command(sender(1, 1), (0.0,) * 8), B)  # the vehicle's own ids
    assert ep.counters["motor_commands_refused"] == 41 and ep.plant.t_s == pytest.approx(0.005)
    assert list(ep.plant.command) == pytest.approx([HOVER] * 8)
    ep.handle_datagram(command(daemon), A)
    assert ep.plant.t_s == pytest.approx(0.010)
    clock.t += 1.5  # the controller is silent for longer than peer_timeout_s
    ep.handle_datagram(command(intruder, (0.3,) * 8), B)
    assert ep.controller == (42, 7) and list(ep.plant.command) == pytest.approx([0.3] * 8)
    ep.handle_datagram(command(daemon), A)  # now the daemon is the one refused
    assert ep.counters["motor_commands_refused"] == 42


def test_the_controller_s_ids_from_another_address_are_refused_while_it_commands():
    # found flying live: zeros with the daemon's own ids (1/191) from a third process's port
    # took the motors and crashed a realtime hover; a restarted daemon (new port) still takes over
    ep, port, clock = make()
    daemon, forger = sender(1, 191), sender(1, 191)
    ep.handle_datagram(command(daemon), A)
    for _ in range(20):
        clock.t += 0.002
        ep.handle_datagram(command(forger, (0.0,) * 8), B)
        ep.handle_datagram(command(daemon), A)
    assert ep.counters["motor_commands_refused"] == 20
    assert list(ep.plant.command) == pytest.approx([HOVER] * 8)
    clock.t += 0.3  # the daemon was killed; its restart commands from a new port
    ep.handle_datagram(command(forger, (0.4,) * 8), B)
    assert ep.controller == (1, 191) and list(ep.plant.command) == pytest.approx([0.4] * 8)
    ep.handle_datagram(command(daemon, (0.0,) * 8), A)  # now the old port is the stranger
    assert ep.counters["motor_commands_refused"] == 21


def test_controller_is_released_by_housekeeping_after_the_peer_timeout():
    ep, port, clock = make(lockstep=False)
    ep.handle_datagram(command(sender(1, 191)), A)
    assert ep.controller == (1, 191)
    clock.t += 0.5
    ep._housekeeping(clock.t)
    assert ep.controller == (1, 191)
    clock.t += 0.6
    ep._housekeeping(clock.t)
    assert ep.controller is None


def param_set(link: mav.MAVLink, name: str, value: float) -> bytes:
    return link.param_set_encode(1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32).pack(link)


def interval(link: mav.MAVLink, msg_id: int, us: float) -> bytes:
    return link.command_long_encode(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, us, 0, 0, 0, 0, 0).pack(link)


def acks(port: MemoryPort, addr) -> list[int]:
    return [m.result for m in port.to(addr) if m.get_type() == "COMMAND_ACK"]


@pytest.mark.parametrize("name, value", [("SITL_ATT_HZ", 0.0), ("SITL_ATT_HZ", 100.0),
                                         ("SITL_LPOS_HZ", 0.0), ("SITL_ESC_HZ", 0.0),
                                         ("SITL_LPOS_HZ", 1e-3), ("SITL_ESC_HZ", 1.0)])
def test_param_set_that_starves_an_attached_controller_is_refused(name, value):
    ep, port, clock = make()
    gcs = sender(255, 190)
    before = ep.params.get(name)
    ep.handle_datagram(command(sender(1, 191)), A)
    ep.handle_datagram(param_set(gcs, name, value), B)
    assert ep.params.get(name) == before and ep.counters["stream_changes_refused"] == 1
    assert any("refused" in m.text for m in port.to(B) if m.get_type() == "STATUSTEXT")


def test_the_controller_may_slow_its_own_position_and_esc_streams():
    ep, port, clock = make()
    daemon = sender(1, 191)
    ep.handle_datagram(command(daemon), A)
    ep.handle_datagram(param_set(daemon, "SITL_LPOS_HZ", 10.0), A)
    ep.handle_datagram(interval(daemon, 291, 20000), A)  # ESC_STATUS at 50 Hz
    assert ep.params.get("SITL_LPOS_HZ") == pytest.approx(10.0) and ep.params.get("SITL_ESC_HZ") == pytest.approx(50.0)
    assert ep.counters["stream_changes_refused"] == 0
    ep.handle_datagram(param_set(sender(255, 190), "SITL_LPOS_HZ", 1.0), B)  # a stranger may not
    assert ep.params.get("SITL_LPOS_HZ") == pytest.approx(10.0) and ep.counters["stream_changes_refused"] == 1


@pytest.mark.parametrize("name, value", [("SITL_CTRL_DT", 1e-9), ("SITL_CMD_TMO", 1e-6),
                                         ("SITL_PEER_TMO", 0.001), ("SITL_INJECT_EN", 1.0)])
def test_parameters_of_the_controllers_service_are_the_controllers_to_set(name, value):
    """Found by ``ftc bench fuzz``: a stranger's SITL_CTRL_DT = 1e-9 stalled the realtime
    physics and crashed the hover; SITL_PEER_TMO / SITL_CMD_TMO / SITL_INJECT_EN would hand
    the motors to the next commander, stop them, or undo --no-inject."""
    ep, port, clock = make(inject_enabled=False)
    daemon = sender(1, 191)
    before = ep.params.get(name)
    ep.handle_datagram(param_set(sender(42, 1), name, value), B)  # no controller yet: accepted
    assert ep.params.get(name) == pytest.approx(value)
    ep.params.set(name, before)
    ep.handle_datagram(command(daemon), A)
    for stranger in (sender(42, 1), sender(255, 190), sender(1, 1)):
        ep.handle_datagram(param_set(stranger, name, value), B)
    assert ep.params.get(name) == before and ep.counters["param_sets_refused"] == 3
    assert any("refused" in m.text for m in port.to(B) if m.get_type() == "STATUSTEXT")
    assert [m.param_value for m in port.to(B) if m.get_type() == "PARAM_VALUE"][-1] == pytest.approx(before)
    ep.handle_datagram(param_set(daemon, name, value), A)  # the controller itself may
    assert ep.params.get(name) == pytest.approx(value)


def test_stream_changes_without_a_controller_and_harmless_ones_are_accepted():
    ep, port, clock = make()
    gcs = sender(255, 190)
    ep.handle_datagram(param_set(gcs, "SITL_LPOS_HZ", 0.0), B)  # no controller yet
    assert ep.params.get("SITL_LPOS_HZ") == 0.0
    ep.handle_datagram(param_set(gcs, "SITL_LPOS_HZ", 50.0), B)
    ep.handle_datagram(command(sender(1, 191)), A)
    ep.handle_datagram(param_set(gcs, "SITL_IMU_HZ", 0.0), B)  # not a stream the controller needs
    ep.handle_datagram(param_set(gcs, "SITL_ATT_HZ", 400.0), B)  # faster is fine
    assert ep.params.get("SITL_IMU_HZ") == 0.0 and ep.params.get("SITL_ATT_HZ") == pytest.approx(400.0)
    ep.handle_datagram(interval(gcs, 30, 100000), B)  # MAVProxy: long SET_MESSAGE_INTERVAL 30 100000
    ep.handle_datagram(interval(gcs, 32, -1), B)
    ep.handle_datagram(interval(gcs, 291, 0), B)  # 0: the default rate
    assert acks(port, B) == [mav.MAV_RESULT_DENIED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_ACCEPTED]
    assert ep.counters["stream_changes_refused"] == 2


def test_unknown_message_ids_are_malformed_and_never_make_a_peer():
    ep, port, clock = make()
    link = sender(1, 191)
    frame = bytearray(command(link))
    frame[7:10] = (0x99, 0x99, 0x00)  # msg id 39321: not in the dialect
    for _ in range(3):
        ep.handle_datagram(bytes(frame), B)
    assert ep.counters["bad_datagrams"] == 3 and ep.link_stats.malformed == 3
    assert ep.link_stats.received == 0 and B not in ep.peers and port.sent == []


@pytest.mark.parametrize("lockstep, flag", [(True, LOCKSTEP_FLAG), (False, 0)])
def test_heartbeat_custom_mode_bit_0_says_lockstep(lockstep, flag):
    ep, port, clock = make(lockstep=lockstep)
    ep.handle_datagram(sender(255, 190).heartbeat_encode(6, 8, 0, 0, 0).pack(sender(255, 190)), B)
    beats = [m for m in port.to(B) if m.get_type() == "HEARTBEAT"]
    assert beats and all(m.custom_mode & 1 == flag for m in beats)


def test_a_signed_sitl_obeys_only_signed_commands_and_counts_the_rest():
    ep, port, clock = make(signing_key=KEY)
    daemon = sender(1, 191)
    signer = Signer(KEY)
    ep.handle_datagram(daemon.heartbeat_encode(18, 8, 0, 0, 0).pack(daemon), A)  # unsigned: display only
    assert A not in ep.peers and port.sent == []
    ep.handle_datagram(command(sender(42, 7), (0.0,) * 8), B)  # unsigned command
    ep.handle_datagram(Signer(passphrase_key("guess")).sign(command(sender(42, 7))), B)
    assert ep.plant.t_s == 0.0 and ep.link_stats.unsigned == 1 and ep.link_stats.bad_signature == 1
    good = signer.sign(command(daemon))
    ep.handle_datagram(good, A)  # generic path (new peer)
    ep.handle_datagram(signer.sign(command(daemon)), A)  # fast path (known peer)
    assert ep.plant.t_s == pytest.approx(0.010) and ep.controller == (1, 191)
    ep.handle_datagram(good, A)  # replayed
    assert ep.link_stats.replayed == 1 and ep.plant.t_s == pytest.approx(0.010)
    unsigned = command(daemon)
    ep.handle_datagram(unsigned, A)  # the controller's own ids, unsigned: refused
    assert ep.link_stats.unsigned == 2 and ep.plant.t_s == pytest.approx(0.010)
    sent = [d for a, d in port.sent if a == A]
    assert sent and all(d[2] & mav.MAVLINK_IFLAG_SIGNED for d in sent)
    assert port.to(A, key=KEY)  # and they verify with the key


def test_realtime_receive_budget_drops_the_excess_but_never_the_controller():
    ep, port, clock = make(lockstep=False, max_datagrams_per_period=5)
    ep.handle_datagram(command(sender(1, 191)), A)  # the controller attaches
    assert ep.controller == (1, 191)
    over = [ep._over_budget(B) for _ in range(8)]
    assert over == [False] * 5 + [True] * 3 and ep.counters["flood_dropped"] == 3
    assert not any(ep._over_budget(A) for _ in range(50))  # the controller is always read
    ep.plant.advance(0.005)  # the next control period: a new budget
    assert not ep._over_budget(B)


def test_max_lag_measures_how_late_the_physics_runs_behind_the_wall_clock():
    ep, port, clock = make(lockstep=False)
    t0 = clock.t
    clock.t = t0 + 0.0051
    ep.clock.realtime_steps(clock.t)  # the first step: the schedule starts after it (plant warm)
    clock.t = t0 + 0.0102
    ep.clock.realtime_steps(clock.t)
    assert ep.plant.t_s == pytest.approx(0.010)
    assert ep.max_lag_ns < 1_000_000 and ep.counters["late_steps"] == 0
    clock.t += 0.030  # a 30 ms stall of the loop: the next step runs 25 ms late
    ep.clock.realtime_steps(clock.t)
    assert ep.max_lag_ns == pytest.approx(25_100_000, abs=200_000) and ep.counters["late_steps"] >= 1
    assert ep.summary()["max_lag_ms"] == pytest.approx(25.1, abs=0.2)
