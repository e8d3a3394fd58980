"""The Lua mixer on a real ArduCopter SITL: boot, requests, refusals, the boot rule and the
confirmation delay (docs/ardupilot.md). Runs where a binary is given,
``OCTO_FTC_ARDUPILOT_SITL=/path/to/arducopter``; skipped otherwise. ArduPilot's own
``octa-quad`` physics is enough here: the script works the same disarmed.
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mixers.airframe import load_airframe
from mixers.ardupilot.factors import FactorExport, export_factors
from mixers.ardupilot.lua import SCRIPT_NAME, parm_text, parse_statustext, render_script

SITL = os.environ.get("OCTO_FTC_ARDUPILOT_SITL", "")
pytestmark = [
    pytest.mark.e2e,
    pytest.mark.skipif(not (SITL and os.access(SITL, os.X_OK)),
                       reason="needs an ArduCopter SITL binary: set OCTO_FTC_ARDUPILOT_SITL"),
]

_INSTANCE = 7                     # SITL instance: SERIAL0 on TCP 5760 + 10 * instance
_PORT = 5760 + 10 * _INSTANCE
_HOME = "-35.363261,149.165230,584,353"


class Link:
    """A MAVLink connection to SITL's SERIAL0 that keeps what the script sent."""

    def __init__(self) -> None:
        from pymavlink import mavutil

        deadline = time.monotonic() + 60.0
        while True:
            try:
                # system 255: SYSID_MYGCS, whose RC overrides ArduPilot accepts
                self.m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{_PORT}", source_system=255,
                                                    autoreconnect=True)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        self.texts: list[tuple[float, str]] = []
        self.named: list[tuple[float, str, float]] = []
        self.mav_type: int | None = None
        self.params: dict[str, float] = {}
        self._beat = 0.0
        self.servo_us: list[int] = []
        self.armed = False

    def pump(self, timeout_s: float) -> Any:
        from pymavlink import mavutil

        now = time.monotonic()
        if now - self._beat >= 0.5:  # ArduPilot sends only to links it has heard from
            self.m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                      0, 0, 0)
            self._beat = now
        msg = self.m.recv_match(blocking=True, timeout=min(timeout_s, 0.5))
        now = time.monotonic()
        if msg is None:
            return None
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            self.texts.append((now, msg.text))
        elif kind == "NAMED_VALUE_FLOAT":
            self.named.append((now, msg.name, msg.value))
        elif kind == "SERVO_OUTPUT_RAW":
            self.servo_us = [getattr(msg, f"servo{k}_raw") for k in range(1, 9)]
        elif kind == "PARAM_VALUE":
            self.params[msg.param_id] = msg.param_value
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.mav_type = msg.type
            self.armed = bool(msg.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
        return msg

    def wait(self, what: str, pred: Any, timeout_s: float) -> float:
        """Pump until ``pred()`` holds; the time it did."""
        deadline = time.monotonic() + timeout_s
        while not pred():
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out waiting for {what}; texts {self.texts[-5:]}")
            self.pump(min(left, 0.2))
        return time.monotonic()

    def param_set(self, value: float) -> float:
        from pymavlink import mavutil

        t = time.monotonic()
        self.m.mav.param_set_send(1, 1, b"SCR_USER1", float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        return t

    def mix_after(self, t: float, mask: int) -> bool:
        return any(ts >= t and name == "FTC_MIX" and value == mask for ts, name, value in self.named)

    def text_after(self, t: float, text: str) -> bool:
        return any(ts >= t and s == text for ts, s in self.texts)


@pytest.fixture(scope="module")
def export() -> FactorExport:
    return export_factors(load_airframe("coax_octo_paper"))


@pytest.fixture(scope="module")
def sitl(export: FactorExport, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Link]:
    work = tmp_path_factory.mktemp("ardupilot_lua")  # a fresh eeprom.bin: nothing stored
    (work / "scripts").mkdir()
    (work / "scripts" / SCRIPT_NAME).write_text(render_script(export), encoding="utf-8")
    defaults = work / "ftc_mixer.parm"
    # ARMING_CHECK 0: the motor-output test arms on the ground without a GPS fix
    defaults.write_text(parm_text(export) + "ARMING_CHECK 0\n", encoding="utf-8")
    log = (work / "sitl.log").open("wb")
    proc = subprocess.Popen([SITL, "--model", "octa-quad", "--speedup", "1", "-I", str(_INSTANCE),
                             "--defaults", str(defaults), "--home", _HOME],
                            cwd=work, stdout=log, stderr=subprocess.STDOUT)
    try:
        link = Link()
        # the first "ready" may go out before ArduPilot has heard from this link: the
        # once-a-second FTC_HASH says the script runs
        link.wait("the script's FTC_HASH", lambda: any(n == "FTC_HASH" for _, n, _ in link.named), 120.0)
        yield link
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def test_script_starts_on_frame_class_17_and_reports_its_hash(sitl: Link, export: FactorExport) -> None:
    sitl.wait("FTC_HASH", lambda: any(n == "FTC_HASH" for _, n, _ in sitl.named), 5.0)
    assert {v for _, n, v in sitl.named if n == "FTC_HASH"} == {float(export.hash24)}
    assert [v for _, n, v in sitl.named if n == "FTC_MIX"][0] == 0.0
    # MAV_TYPE_OCTOROTOR once Motors_dynamic:init(8) ran (a quadrotor, the default, before)
    sitl.wait("an octorotor's heartbeat", lambda: sitl.mav_type == 14, 5.0)


def test_requests_are_confirmed_and_refusals_keep_the_last_set(sitl: Link, export: FactorExport) -> None:
    delays = []
    masks = [s.mask for s in export.sets[1:]][:20] + [0]
    for mask in masks:
        t = sitl.param_set(mask)
        done = sitl.wait(f"FTC_MIX {mask}", lambda: sitl.mix_after(t, mask), 2.0)
        delays.append(done - t)
        text = "FTC mixer 0x%02X loaded: " % mask
        sitl.wait("its STATUSTEXT", lambda: any(ts >= t and s.startswith(text) for ts, s in sitl.texts), 2.0)
    p50, p95 = np.percentile(delays, [50, 95])
    print(f"\nconfirmation delay over {len(delays)} requests: p50 {p50 * 1e3:.1f} ms, "
          f"p95 {p95 * 1e3:.1f} ms, max {max(delays) * 1e3:.1f} ms")
    assert p95 <= 0.1
    t = sitl.param_set(0x10)
    sitl.wait("0x10", lambda: sitl.mix_after(t, 0x10), 2.0)
    for bad, shown in ((255.0, "0xFF"), (2.5, "0x??"), (-1.0, "-1")):
        t = sitl.param_set(bad)
        expected = f"FTC mixer {shown} refused (unknown set), keeping 0x10"
        sitl.wait(expected, lambda: sitl.text_after(t, expected), 2.0)
        message = parse_statustext(expected)
        assert message is not None and message.kept == 0x10
        assert sitl.mix_after(t, 0x10)


def _hold_throttle(sitl: Link, duration_s: float) -> None:
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        sitl.m.mav.rc_channels_override_send(1, 1, 1500, 1500, 1620, 1500, 0, 0, 0, 0)
        sitl.pump(0.2)


def test_a_loaded_set_drives_the_motor_outputs(sitl: Link) -> None:
    # Armed in STABILIZE at a fixed throttle: a failed set's motors go to MOT_SPIN_MIN
    # (1150 us, zero thrust on the pinned curve), the others carry the load; so factor slot
    # k-1 is ArduPilot motor k, servo output k.
    from pymavlink import mavutil

    sitl.m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                 mavutil.mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 50000, 0, 0, 0, 0, 0)
    t = sitl.param_set(0)
    sitl.wait("nominal", lambda: sitl.mix_after(t, 0), 2.0)
    asked = [0.0]

    def arm() -> bool:  # refused until the EKF has aligned: asked again every second
        if time.monotonic() - asked[0] >= 1.0:
            sitl.m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                         1, 21196, 0, 0, 0, 0, 0)
            asked[0] = time.monotonic()
        return sitl.armed

    sitl.wait("armed", arm, 60.0)
    try:
        _hold_throttle(sitl, 3.0)
        nominal = list(sitl.servo_us)
        assert len(nominal) == 8 and min(nominal) > 1300, (nominal, sitl.texts[-8:])
        for mask, off in ((0x10, {5}), (0x50, {5, 7})):
            t = sitl.param_set(mask)
            sitl.wait(f"{mask:#x}", lambda: sitl.mix_after(t, mask), 2.0)
            _hold_throttle(sitl, 1.0)
            out = sitl.servo_us
            assert all(abs(out[k - 1] - 1150) <= 2 for k in off), out
            assert all(out[k - 1] > 1300 for k in range(1, 9) if k not in off), out
    finally:
        sitl.m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                     0, 21196, 0, 0, 0, 0, 0)
        sitl.pump(1.0)


def test_boot_rule_resets_a_stored_request_across_a_reboot(sitl: Link) -> None:
    from pymavlink import mavutil

    t = sitl.param_set(0x10)  # saved to storage by ArduPilot
    sitl.wait("0x10", lambda: sitl.mix_after(t, 0x10), 2.0)
    time.sleep(1.0)  # let the parameter reach storage
    t_reboot = time.monotonic()
    sitl.m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0,
                                 1, 0, 0, 0, 0, 0, 0)
    t_ready = sitl.wait("the script's ready after the reboot",
                        lambda: sitl.text_after(t_reboot, "FTC mixer script ready, nominal"), 90.0)
    sitl.wait("FTC_MIX 0", lambda: sitl.mix_after(t_reboot, 0), 3.0)
    sitl.params.pop("SCR_USER1", None)
    sitl.m.mav.param_request_read_send(1, 1, b"SCR_USER1", -1)
    sitl.wait("SCR_USER1's value", lambda: "SCR_USER1" in sitl.params, 5.0)
    assert sitl.params["SCR_USER1"] == 0.0
    sitl.wait("a heartbeat after the reboot", lambda: sitl.mix_after(t_ready + 1.0, 0), 3.0)
    assert not any(ts >= t_ready and name == "FTC_MIX" and value == 0x10 for ts, name, value in sitl.named)
