"""End to end on loopback: the daemon's links hold to their peers while a realtime SITL
hovers at 1 m (``ftc sitl --realtime`` sending to the daemon's ``udpin`` vehicle port,
``ftc run --gcs udpin:...``; the rig of ``ftc bench fuzz``). What the SITL's truth logs
(state.csv, truth.jsonl) say happened to the vehicle is asserted.

One flight, two attacks one after the other:

- A spoofer sends ATTITUDE with roll + 0.3 rad to the vehicle port from system 1
  component 154, and with the vehicle's own ids 1/1 from another address, at the
  vehicle's rate: all counted foreign (by reason), the hover unchanged.
- Then a GCS fuzz flood at about 4,000 datagrams/s from 8 source addresses: no isolation,
  the hover unchanged, and nothing but allowlisted, rate-limited commands reached the
  vehicle (the SITL's counters: nothing refused, no fault, nothing it did not get from
  the daemon).

No rpm telemetry (``use_esc = false``), as in tests/test_e2e_link_attacks.py: a
scheduling stall on this shared machine must not hide what these tests look at.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from ftc_service.control.events import read_events
from ftc_service.gcs.link import FORWARD_BURST, FORWARD_HZ
from ftc_service.harness.bench_fuzz import FUZZ_AT_S, TAKEOFF_S, _start_rig, altitude_error_m
from ftc_service.harness.holdout_attacks import gcs_fuzz_flood, spoof_attitude
from ftc_service.harness.rig import stop_all

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(90)]
ATTACK_S = 3.0  # seconds of each attack, from FUZZ_AT_S (6 s: hovering since about 4 s)
STOP_S = FUZZ_AT_S + 2 * ATTACK_S + 1.5
#: What the daemon may forward to the vehicle with the autopilot identity and no
#: gcs_allow_inject: MAV_CMD_REQUEST_MESSAGE of the vehicle's telemetry.
ALLOWED = {"COMMAND_LONG 512", "COMMAND_INT 512"}


def run(tmp_path: Path, attack) -> tuple[dict, dict, list, list, dict]:
    """Hover, ``attack(ports, t0)`` from FUZZ_AT_S for ATTACK_S; the SITL stops at STOP_S."""
    sitl, daemon, ports, t0 = _start_rig("daemon", tmp_path, None, STOP_S, esc=False)
    try:
        time.sleep(max(0.0, t0 + FUZZ_AT_S - time.monotonic()))
        sent = attack(ports, t0)
        assert sitl.wait(STOP_S + 30.0) == 0, sitl.stderr()[-2000:]
        time.sleep(0.2)
        assert daemon.stop() == 0, daemon.stderr()[-2000:]
    finally:
        stop_all([daemon, sitl])
    events = read_events(tmp_path / "events.jsonl")
    stopped = next(e for e in reversed(events) if e["kind"] == "stopped")
    sitl_summary = json.loads(sitl.stdout().strip().splitlines()[-1])
    return stopped, sitl_summary, events, read_events(tmp_path / "truth.jsonl"), sent


def assert_hover_unchanged(tmp_path: Path, events: list, truth: list) -> None:
    assert not [e for e in events if e["kind"] == "fault_isolated"]
    # (the daemon starts first in this rig: the SITL's ESC failsafe before take-off is start-up)
    assert not [r for r in truth if r["kind"] in ("fault_injected", "crash", "esc_failsafe")
                and r.get("t_s", 0.0) >= TAKEOFF_S]
    err = altitude_error_m(tmp_path / "state.csv", FUZZ_AT_S - 1.0, FUZZ_AT_S + 2 * ATTACK_S)
    assert err is not None and err <= 0.2


def spoof_then_flood(ports: dict, t0: float) -> dict:
    """ATTITUDE (roll + 0.3 rad, stamped on the vehicle's clock) at 200 Hz from 1/154 and
    from 1/1 on another socket (the attack of ``ftc bench holdout`` item 1) for ATTACK_S,
    then the fuzz of ``ftc bench fuzz --targets gcs`` at 4,000/s from 8 sockets (item 2)
    for ATTACK_S: one flight for both (each is counted on its own link)."""
    spoofed = spoof_attitude(ports, t0, ATTACK_S)
    return {"spoofed": spoofed, **gcs_fuzz_flood(ports, ATTACK_S)}


def test_foreign_attitude_then_a_gcs_flood_change_nothing_and_only_allowlisted_commands_pass(tmp_path):
    stopped, sitl_summary, events, truth, sent = run(tmp_path, spoof_then_flood)
    # ATTITUDE from component 154 and from another address: foreign, by reason, not flown
    by_reason = stopped["vehicle_foreign_by_reason"]
    lost = stopped["vehicle_kernel_dropped"]
    for reason, n in sent["spoofed"].items():
        assert n - lost <= by_reason[reason] <= n, (reason, n, by_reason)
    assert stopped["vehicle_address_relocks"] == 0
    # the GCS flood
    assert sent["flood"] > 0.8 * 4000 * ATTACK_S
    # the excess was dropped and counted: in the socket (reading paused), per source, in the queue
    dropped = stopped["gcs_kernel_dropped"] + stopped["gcs_source_limited"] + stopped["gcs_queue_dropped"]
    assert stopped["gcs_received"] + stopped["gcs_malformed"] > 0 and dropped > 0
    forwarded = stopped["gcs_forwarded"]
    assert set(forwarded) <= ALLOWED, forwarded
    assert sum(forwarded.values()) <= len(ALLOWED) * (FORWARD_BURST + FORWARD_HZ * (STOP_S + 1.0))
    # the SITL got nothing the daemon did not send, refused nothing, took no fault
    assert sitl_summary["received"] <= stopped["vehicle_sent"]
    for key in ("faults_accepted", "param_sets_refused", "stream_changes_refused", "motor_commands_refused",
                "not_for_us", "flood_dropped"):
        assert sitl_summary[key] == 0, (key, sitl_summary)
    assert sitl_summary["unsupported_commands"] <= forwarded.get("COMMAND_INT 512", 0)
    assert stopped["gcs_heartbeats"] > 0 and stopped["core_errors"] == 0
    assert_hover_unchanged(tmp_path, events, truth)
    print(json.dumps({k: stopped[k] for k in ("late_periods", "latency_p99_us", "loop_overruns", "periods",
                                              "gcs_received", "gcs_source_limited", "gcs_queue_dropped",
                                              "gcs_kernel_dropped", "gcs_forwarded")}))
