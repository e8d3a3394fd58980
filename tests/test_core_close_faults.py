"""Close and simultaneous faults, stuck rotors without rpm, the interference airframe and the
observer's arming: closed-loop flights in process, observer alone (issue 10 items 4-6).

Measured before this change (``ftc bench detect``, docs/core.md): simultaneous pairs never
isolated, a stuck rotor without rpm named its diagonal partner, then that one's partner, then
crashed (9 of 16), a fault at 0.15 m in the climb took 0.5 s.
"""

import tempfile

import pytest

from sitl.scenario import parse_scenario
from ftc_service.harness.bench_detect import _scenario_dict
from ftc_service.harness.simulate import run_simulation


def fly(faults, *, airframe="coax_octo_paper", land_s=4.5, duration_s=8.5, seed=1, plant=None):
    d = _scenario_dict("close-faults", [{"t_s": t, "motor": m, "type": k} for t, m, k in faults],
                       airframe=airframe, seed=seed, plant=plant)
    d["duration_s"], d["flight"]["land_s"] = duration_s, land_s
    with tempfile.TemporaryDirectory() as tmp:
        return run_simulation(parse_scenario(d), tmp)


@pytest.mark.parametrize("airframe, pair, kind", [
    ("coax_octo_interference", (1, 4), "distinct"),     # unique pattern: decided from the residuals
    ("coax_octo_paper", (1, 3), "coinciding"),          # looks like {2, 4}: one excitation
    ("coax_octo_paper", (3, 8), "cancelling"),          # only thrust is lost: excitations
])
def test_a_simultaneous_pair_of_each_class_is_isolated(airframe, pair, kind):
    from mixers.airframe import load_airframe
    from mixers.ambiguity import pair_classes
    from mixers.table import default_table

    af = load_airframe(airframe)
    assert {c.pair: c.kind for c in pair_classes(af, default_table(af))}[pair] == kind
    s = fly([(3.0, m, "off") for m in pair], airframe=airframe)
    assert s["survived"] and s["landed"] and s["wrong_isolations"] == 0
    assert s["final_failed"] == list(pair) and all(f["correct"] for f in s["faults"])
    latency = max(f["latency_s"] for f in s["faults"])
    assert latency <= (0.15 if kind == "distinct" else 0.4)


@pytest.mark.parametrize("pair", [(1, 4), (5, 8)])
def test_a_simultaneous_yaw_sacrificed_pair_is_isolated(pair):
    """Two rotors of one spin on adjacent arms leave a ``yaw_sacrificed`` set (issue 22: 0 of
    48 decided, 48 crashed, while the fit took only pairs leaving a ``controllable`` one).
    Their roll and pitch are those of the two unlike-spin pairs of the same arms and their
    yaw is twice a rotor's: the yaw channel alone never decides between them, an excitation
    does (0.27 s for {1, 4}, 0.245 s for {5, 8}, seed 1)."""
    from mixers.airframe import load_airframe
    from mixers.table import default_table

    af = load_airframe("coax_octo_paper")
    assert str(default_table(af).entry(pair).status) == "yaw_sacrificed"
    s = fly([(3.0, m, "off") for m in pair])
    assert s["survived"] and s["landed"] and s["wrong_isolations"] == 0
    assert s["final_failed"] == list(pair) and all(f["correct"] for f in s["faults"])
    assert max(f["latency_s"] for f in s["faults"]) <= 0.4


@pytest.mark.parametrize("t_s, where", [(4.0, "hover"), (1.5, "climb")])
def test_a_stuck_rotor_without_rpm_does_not_crash(t_s, where):
    """Motor 1 stuck; the landing at 7 s moves its command. Before: motors 6 (or 5) then their
    partner were isolated and the vehicle tipped over."""
    s = fly([(t_s, 1, "stuck")], land_s=7.0, duration_s=11.0)
    assert s["survived"] and s["landed"] and s["wrong_isolations"] == 0


def test_a_fault_low_in_the_climb_is_isolated_at_once():
    """0.15 m up in the climb the rotors already carry the vehicle: the observer runs (it
    used to wait for 0.3 m, 0.5 s of tilting)."""
    s = fly([(1.02, 2, "off")], land_s=4.0, duration_s=6.0)
    f = s["faults"][0]
    assert f["correct"] and f["latency_s"] <= 0.1 and s["survived"]


def test_interference_freewheel_single_fault_names_no_partner():
    """coax_octo_interference, freewheeling cut rotor, observer alone, seed 3, motor 5: the
    partner of the cut rotor's arm neighbour used to be isolated right after the hold-off."""
    s = fly([(4.0, 5, "off")], airframe="coax_octo_interference", seed=3, land_s=7.0, duration_s=10.0,
            plant={"off_mode": "freewheel"})
    assert s["final_failed"] == [5] and s["wrong_isolations"] == 0 and s["survived"]


@pytest.mark.parametrize("airframe, seed, pair", [
    ("coax_octo_paper", 7, (3, 5)),         # was named {3, 6}, its yaw_sacrificed twin: crashed
    ("coax_octo_interference", 9, (2, 8)),  # was named {1, 8}, then 2 as well: crashed
    ("coax_octo_paper", 10, (3, 8)),        # cancelling: was named {1, 6} by 72, then {3, 8} too
])
def test_a_simultaneous_pair_is_not_named_by_the_noise(airframe, seed, pair):
    """Flights of ``sitl/campaigns/observer-simultaneous.toml`` (hover at 1 m, the pair at
    8 s, no rpm) that the fit decided on noise. Every row of its window is measured from
    the window's first sample, and that sample's noise counted once per row looked like
    evidence (a margin of 60 for {3, 6}); between pairs that only an excitation tells
    apart (the cancelling class) the data differ only through the commands, which follow
    the noise the controller reacts to. Now the rows are whitened and such twins wait for
    an excitation."""
    s = campaign_flight("observer-simultaneous", airframe=airframe, seed=seed, sequence=pair, esc_telemetry_hz=0.0)
    assert "error" not in s, s.get("error")
    assert s["survived"] and s["landed"] and s["wrong_isolations"] == 0
    assert s["final_failed"] == list(pair) and all(f["correct"] for f in s["faults"])


def campaign_flight(spec: str, **match) -> dict:
    """The results line of one flight of a shipped campaign spec (in process, no files)."""
    from ftc_service.harness.campaign import fly as fly_campaign, plan_campaign
    from ftc_service.offline.campaign_spec import load_spec

    flights, base = plan_campaign(load_spec(spec))
    (flight,) = [f for f in flights if all(getattr(f, k) == v for k, v in match.items())]
    return fly_campaign((flight, base, None))


@pytest.mark.parametrize("seed, pair, by", [(4, (1, 4), "arm"), (6, (3, 5), "yaw")])
def test_a_simultaneous_pair_cuts_no_healthy_rotor_of_an_arm_opposite_an_uncertain_partner(seed, pair, by):
    """Flights of ``sitl/campaigns/observer-simultaneous.toml`` on the interference airframe
    without rpm: the cut rotors braked, so their partners give more than the middle
    efficiency the model flies them with while they might coast, which has the signature
    of a deficit on the opposite arms. The sign table named a healthy rotor there 1.1-1.5 s
    after the switch (by the arm rule or the yaw test, ``by``); now that arm needs the
    residual an uncertain thrust cannot explain (the detection is cleared: a false alarm,
    no isolation)."""
    s = campaign_flight("observer-simultaneous", airframe="coax_octo_interference", seed=seed, sequence=pair,
                        esc_telemetry_hz=0.0)
    assert "error" not in s, s.get("error")
    assert s["survived"] and s["landed"] and s["wrong_isolations"] == 0, by
    assert s["final_failed"] == list(pair) and all(f["correct"] for f in s["faults"])
