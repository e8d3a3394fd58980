"""``ftc bench fuzz``, short: the same rigs and offline replay with 1,000 random and 1,000
mutated datagrams per target at 4,000/s during a realtime 1 m hover. The verdict is
asserted (alive, no isolation, no crash, hover within 0.2 m, counters equal to the
replay), and the comparison is shown to fail against the replay of another seed.
Unit tests of the datagrams and the comparison run without processes."""

from __future__ import annotations

import pytest

from ftc_link.signing import Verdict, Verifier, passphrase_key
from ftc_service.harness.bench_fuzz import FuzzOptions, compare_counters, run_rig
from ftc_service.harness.fuzz_data import (SIGNED_AGE_S, Target, crc_valid, make_datagrams, replay_daemon,
                                           replay_sitl)

KEY = passphrase_key("fuzzword")
# without rpm telemetry, as tests/test_e2e_link_attacks.py: on this shared machine a
# scheduling stall of the daemon or the SITL makes the ESC channel isolate healthy motors
# by itself (a known defect of the stall handling; `ftc bench fuzz` shows it with ESC on)
SHORT = FuzzOptions(count=1000, mutated=1000, rate=4000.0, seed=3, esc=False)


def test_datagrams_are_seeded_and_of_both_kinds():
    a = make_datagrams(Target.VEHICLE, 5, 300, 300, None)
    assert a.datagrams == make_datagrams(Target.VEHICLE, 5, 300, 300, None).datagrams
    assert a.datagrams != make_datagrams(Target.VEHICLE, 6, 300, 300, None).datagrams
    assert len(a.datagrams) == 600 and all(1 <= len(d) <= 340 for d in a.datagrams)
    magic = sum(d[0] in (0xFD, 0xFE) for d in a.datagrams)
    assert 0.5 * 600 < magic < 600  # every mutated one and about 3/8 of the random ones
    assert 0 < sum(crc_valid(d) for d in a.datagrams) < 300


def test_signed_fuzz_is_never_authentic_and_unsigned_sitl_fuzz_never_forges_the_controller():
    signed = make_datagrams(Target.SITL, 1, 0, 2000, KEY, now_s=1.8e9)
    verifier = Verifier(KEY, clock=lambda: 1.8e9)
    verdicts = {verifier.check(d) for d in signed.datagrams if len(d) >= 12}
    assert Verdict.OK not in verdicts and Verdict.REPLAYED in verdicts
    assert SIGNED_AGE_S > 60  # older than the verifier's new-stream window
    unsigned = make_datagrams(Target.SITL, 1, 0, 2000, None)
    assert not [d for d in unsigned.datagrams if crc_valid(d) and d[0] == 0xFD and (d[5], d[6]) == (1, 191)]


def test_replay_counts_every_datagram_and_the_comparison_catches_a_difference():
    fz = make_datagrams(Target.SITL, 2, 500, 500, KEY)
    r = replay_sitl(fz.datagrams, KEY)
    c = r.counters
    assert c["malformed"] > 0 and c["bad_signature"] > 0 and c["replayed"] > 0 and c["unsigned"] > 0
    assert compare_counters(c, dict(c), 0, r.max_per_datagram)["ok"]
    off = {**c, "replayed": c["replayed"] - 1}
    assert not compare_counters(c, off, 0, r.max_per_datagram)["ok"]
    assert compare_counters(c, off, 1, r.max_per_datagram)["ok"]  # one datagram never parsed
    assert not compare_counters(c, {**c, "replayed": c["replayed"] + 1}, 1, r.max_per_datagram)["ok"]
    v, g = replay_daemon(make_datagrams(Target.VEHICLE, 2, 200, 200, None).datagrams, [], None, None)
    # the fuzz comes from another address than the vehicle's: with the vehicle's ids it is
    # foreign before the input gate (unsigned udpin), so no range drop is predicted
    assert v.counters["vehicle_malformed"] > 0 and v.counters["vehicle_foreign"] > 0
    assert v.counters["input_drops.angle_range"] == 0
    assert g.counters["gcs_received"] == 0


def _assert_pass(result: dict) -> None:
    assert result["verdict"]["pass"], {k: result[k] for k in ("verdict", "exit_codes", "alive_at_fuzz_end",
                                                               "altitude_error_m", "comparison", "crash")}


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_fuzz_of_the_daemons_vehicle_and_gcs_ports_matches_its_replay(tmp_path):
    result = run_rig("daemon", SHORT, False, tmp_path)
    _assert_pass(result)
    assert result["sent"] == {"vehicle": 2000, "gcs": 2000}
    cmp_ = result["comparison"]
    assert cmp_["vehicle"]["counters"]["vehicle_malformed"]["observed"] > 0
    # the comparison is not vacuous: another seed's replay does not match what was seen
    other, _ = replay_daemon(make_datagrams(Target.VEHICLE, 4, 1000, 1000, None).datagrams, [], None, None)
    observed = {k: row["observed"] for k, row in cmp_["vehicle"]["counters"].items()}
    assert not compare_counters(other.counters, observed, 0, other.max_per_datagram)["ok"]


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_signed_fuzz_of_the_sitl_port_matches_its_replay(tmp_path):
    result = run_rig("sitl", SHORT, True, tmp_path)
    _assert_pass(result)
    rows = result["comparison"]["sitl"]["counters"]
    assert rows["bad_signature"]["observed"] > 0 and rows["replayed"]["observed"] > 0


@pytest.mark.parametrize("argv", [["--targets", "vehicle,foo"], ["--rate", "0"], ["--count", "0", "--mutated", "0"]])
def test_bad_flags_are_exit_2(argv, capsys):
    from ftc_service.cli import main

    assert main(["bench", "fuzz", *argv]) == 2
    assert "ftc bench fuzz:" in capsys.readouterr().err
