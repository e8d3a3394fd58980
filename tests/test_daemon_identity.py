"""The vehicle link takes only the configured vehicle's (system, component).

A second component of the vehicle's own system (same system id, another component id)
sending telemetry is counted foreign (``vehicle_foreign``) and dropped: its ATTITUDE is
not flown on (no command answers it, the vehicle clock does not move), its position and
ESC samples never reach the core. On a signed link the same holds for a component that
signs with the link's key: the signature says the sender holds the key, not which
component it is. Memory transport, manual wall clock, the SITL plant as the vehicle.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from ftc_link.signing import passphrase_key
from ftc_link.transport import memory_pair
from ftc_service.runtime.clock import ManualClock
from ftc_service.runtime.daemon import Daemon, DaemonOptions
from sitl.esc_status import pack_esc_status
from test_daemon_loop import ScriptedVehicle, drain, new_core

pytestmark = pytest.mark.timeout(120)

KEY = passphrase_key("identity")


def second_component_burst(vehicle: ScriptedVehicle, component: int) -> list[bytes]:
    """ATTITUDE (stamped one period on, so the clock would accept it), LOCAL_POSITION_NED
    (10 m off) and both ESC_STATUS halves, from ``(1, component)``."""
    other = mavlink.MAVLink(None, srcSystem=1, srcComponent=component)
    t_ms = round(vehicle.plant.sense().t_s * 1e3) + 5
    return [other.local_position_ned_encode(t_ms, 10.0, 10.0, -10.0, 0, 0, 0).pack(other),
            pack_esc_status(other, t_ms / 1e3, 0, [0, 0, 0, 0]),
            pack_esc_status(other, t_ms / 1e3, 4, [0, 0, 0, 0]),
            other.attitude_encode(t_ms, 0.5, -0.5, 1.0, 3.0, 3.0, 3.0).pack(other)]


def run_attack(tmp_path, key: bytes | None) -> tuple[Daemon, dict, int]:
    async def main():
        ours, theirs = memory_pair(key)
        daemon = Daemon(new_core(), ours, DaemonOptions(), clock=ManualClock(), log_dir=tmp_path,
                        log=lambda line: None)
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(0)
        await asyncio.wait_for(theirs.recv(), 5.0)  # the first HEARTBEAT
        vehicle = ScriptedVehicle(theirs)
        await vehicle.fly(150)  # airborne: take-off at 0.5 s
        periods, pos = daemon.stats.periods, daemon.core.position
        t_before = daemon.summary()["vehicle_time_s"]
        for packet in second_component_burst(vehicle, component=2):
            await theirs.send(packet)  # signed with the link's key on a signed link
        for _ in range(5):
            await asyncio.sleep(0)
        answered = [m for m in drain(theirs) if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
        assert not answered, "an ATTITUDE of component 2 was flown on"
        assert daemon.stats.periods == periods and daemon.core.position is pos
        assert daemon.summary()["vehicle_time_s"] == t_before
        await vehicle.fly(50)  # the vehicle's own stream flies on, none of it stale
        daemon.request_stop("test")
        assert await asyncio.wait_for(task, 5) == 0
        return daemon, daemon.summary(), len(answered)

    return asyncio.run(main())


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_a_second_component_of_the_vehicle_s_system_is_foreign_and_not_flown_on(tmp_path, signed):
    daemon, s, _ = run_attack(tmp_path, KEY if signed else None)
    assert s["vehicle_signed"] is signed
    assert s["vehicle_foreign"] == 4  # position, two ESC halves, ATTITUDE
    assert s["periods"] == 200 and s["vehicle_stale"] == 0 and s["missed_periods"] == 0
    assert s["vehicle_bad_signature"] == 0 and s["vehicle_unsigned"] == 0 and s["vehicle_replayed"] == 0
    assert daemon.core.failed == () and s["input_drops"] == {k: 0 for k in s["input_drops"]}
    assert np.isfinite(daemon.core.position.pos_ned_m).all()
    assert abs(daemon.core.position.pos_ned_m[0]) < 1.0  # not the forged 10 m north
