"""``ftc campaign``: spec validation, grid expansion, aggregates, executors, resume."""

from __future__ import annotations

import json

import pytest

from ftc_service import cli
from ftc_service.offline.campaign_results import read_results
from ftc_service.offline.campaign_spec import CampaignError, expand, load_spec, parse_spec
from ftc_service.offline.campaign_stats import aggregate, group_stats, wilson_interval
from ftc_service.harness.campaign import WALL_CLOCK_FIELDS, plan_campaign, run_campaign

SHORT_SCENARIO = """name = "short"
duration_s = 8.0
seed = 1
[flight]
takeoff_s = 0.5
altitude_m = 1.0
land_s = 6.5
[sitl]
esc_telemetry_hz = 100
"""


def spec_file(tmp_path, extra=""):
    (tmp_path / "short.toml").write_text(SHORT_SCENARIO)
    path = tmp_path / "spec.toml"
    path.write_text(f'''name = "dozen"
base_scenario = "{tmp_path / 'short.toml'}"
detectors = ["octo", "oracle"]
seeds = [1]
esc_telemetry_hz = [0, 100]
{extra}
[faults]
sets = [[6], [2, 6]]
orders = "all"
first_s = 3.0
gap_s = [1.5]
type = "off"
''')
    return path


def stripped(path):
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK_FIELDS} for r in read_results(path)[0]]


# ----------------------------------------------------------------- the spec
def test_spec_rejects_unknown_keys_and_bad_values_with_the_field_named():
    with pytest.raises(CampaignError) as err:
        parse_spec({"name": "x", "detector": ["octo"], "faults": {"sizes": [1], "gaps": [1.0]}})
    msg = str(err.value)
    assert "detector: unknown key" in msg and "faults.gaps: unknown key" in msg
    with pytest.raises(CampaignError, match="detectors"):
        parse_spec({"name": "x", "detectors": ["octo", "betaflight"]})
    with pytest.raises(CampaignError, match="effectiveness"):
        parse_spec({"name": "x", "faults": {"type": "partial"}})
    with pytest.raises(CampaignError, match="seeds: give at least one"):
        parse_spec({"name": "x", "seeds": []})
    with pytest.raises(CampaignError, match="repeats"):
        parse_spec({"name": "x", "esc_telemetry_hz": [100, 100]})
    with pytest.raises(CampaignError, match="distinct motors"):
        parse_spec({"name": "x", "faults": {"sets": [[1, 1]]}})
    with pytest.raises(CampaignError, match="faults.sets.0.0: Input should be less than or equal to 12"):
        parse_spec({"name": "x", "faults": {"sets": [[13]]}})          # no airframe has 13 rotors
    nine = parse_spec({"name": "x", "faults": {"sets": [[9]]}})       # the airframe decides at expansion
    with pytest.raises(CampaignError, match=r"faults.sets: motor 9 must be 1\.\.8 on coax_octo_paper"):
        expand(nine, "coax_octo_paper")
    with pytest.raises(CampaignError, match=r"faults.sizes: a size must be 1\.\.8 on coax_octo_paper"):
        expand(parse_spec({"name": "x", "faults": {"sizes": [9]}}), "coax_octo_paper")


def test_the_spec_takes_exactly_the_registry_s_detectors():
    from ftc_service.control.detectors import registry

    assert parse_spec({"name": "x", "detectors": list(registry.names())}).detectors == registry.names()
    with pytest.raises(CampaignError, match="detectors.0: unknown detector 'magic'; choose one of "
                       + ", ".join(registry.names())):
        parse_spec({"name": "x", "detectors": ["magic"]})


def test_the_comparison_spec_is_every_single_and_double_that_stays_controllable():
    spec = load_spec("compare")
    flights, base = plan_campaign(spec)
    assert base["faults"] == [] and base["name"] == "campaign-hover" and base["flight"]["takeoff_s"] == 2.0
    seqs = {f.sequence for f in flights}
    # 8 singles and the 16 controllable + 8 yaw_sacrificed doubles (docs/mixers.md) in both orders
    assert sum(len(s) == 1 for s in seqs) == 8 and sum(len(s) == 2 for s in seqs) == 48
    assert len(flights) == 56 * 3 * 2 * 5 == 1680
    assert {f.status for f in flights} == {"controllable", "yaw_sacrificed"}
    assert {f.gap_s for f in flights if len(f.sequence) == 1} == {None}
    assert flights == sorted(flights, key=lambda f: f.sort_key) and len({f.id for f in flights}) == 1680
    one = parse_spec({"name": "x", "faults": {"sizes": [2], "statuses": ["yaw_sacrificed"], "orders": "one"}})
    ones = expand(one, "coax_octo_paper")
    assert len(ones) == 8 and all(f.status == "yaw_sacrificed" and f.sequence == tuple(sorted(f.sequence))
                                  for f in ones)
    assert (1, 4) in {f.sequence for f in ones}  # the paper's critical case, zero-yaw hover 


def test_a_gap_of_zero_fails_the_motors_at_the_same_instant():
    spec = parse_spec({"name": "x", "faults": {"sets": [[1, 4]], "orders": "one", "first_s": 8.0, "gap_s": [0.0]}})
    flights, _ = plan_campaign(spec)
    assert flights and all(f.gap_s == 0.0 and f.fault_times_s() == [8.0, 8.0] and "_m1-4_g0_off_" in f.id
                           for f in flights)


def test_explicit_sequences_fly_in_their_order_at_each_altitude():
    from ftc_service.harness.campaign import _scenario_of

    spec = parse_spec({"name": "x", "altitudes_m": [12.0, 30.0], "esc_telemetry_hz": 0,
                       "faults": {"sequences": [[1, 3, 2], [1, 2, 5, 6]], "first_s": 8.0, "gap_s": [0.1]}})
    flights, base = plan_campaign(spec)
    assert [(f.altitude_m, f.sequence, f.status) for f in flights] == [
        (12.0, (1, 3, 2), "uncontrollable"), (12.0, (1, 2, 5, 6), "equilibrium_only"),
        (30.0, (1, 3, 2), "uncontrollable"), (30.0, (1, 2, 5, 6), "equilibrium_only")]
    assert flights[0].id == "octo_coax_octo_paper_a12_m1-3-2_g0.1_off_esc0_s1"
    assert flights[0].record()["altitude_m"] == 12.0 and "altitude_m" not in expand(
        parse_spec({"name": "y"}), "coax_octo_paper")[0].record()
    sc = _scenario_of(flights[2], base)
    assert sc.flight.altitude_m == 30.0 and [f.motor for f in sc.faults] == [1, 3, 2]
    for bad in ({"faults": {"sets": [[1]], "sequences": [[1]]}}, {"faults": {"sequences": [[1, 1]]}},
                {"altitudes_m": [12.0, 12.0]}, {"altitudes_m": []}):
        with pytest.raises(CampaignError):
            parse_spec({"name": "x", **bad})


def test_a_failure_planned_after_the_landing_is_an_error(tmp_path):
    spec = parse_spec({"name": "x", "faults": {"sets": [[1, 3]], "first_s": 60.0, "gap_s": [10.0]}})
    with pytest.raises(CampaignError, match="lower first_s or gap_s"):
        plan_campaign(spec)


# ----------------------------------------------------------------- the aggregates
def test_wilson_interval_known_answers():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(0, 0) is None


def test_latency_percentiles_are_over_isolated_faults_and_missed_ones_are_counted_apart():
    def fault(lat, correct=True):
        return {"latency_s": lat, "correct": correct and lat is not None}
    lines = [{"survived": True, "faults": [fault(0.1), fault(None)], "false_alarms": 1, "wrong_isolations": 0},
             {"survived": False, "faults": [fault(0.3), fault(0.2, correct=False)], "false_alarms": 0,
              "wrong_isolations": 1}]
    g = group_stats(lines)
    assert (g["flights"], g["survived"], g["faults"], g["isolated"], g["missed"]) == (2, 1, 4, 3, 1)
    assert g["correct_isolation_rate"] == 0.5 and g["false_alarms"] == 1 and g["wrong_isolations"] == 1
    assert g["latency_s"] == {"p50": 0.2, "p95": pytest.approx(0.29), "max": 0.3}
    assert group_stats([{"survived": True, "faults": [fault(None)]}])["latency_s"]["p50"] is None


# ----------------------------------------------------------------- flying it
@pytest.mark.e2e
def test_pool_and_dask_give_identical_results_and_resume_flies_only_what_is_missing(tmp_path, capsys):
    spec = load_spec(spec_file(tmp_path))
    pool = run_campaign(spec, tmp_path / "pool", workers=2, report=False, progress=False)
    assert pool["flights"] == 12 and pool["errors"] == 0 and pool["executor"] == "pool"
    dask = run_campaign(spec, tmp_path / "dask", workers=2, dask="local", report=False, progress=False)
    assert dask["executor"] == "dask-local"
    ref = stripped(tmp_path / "pool" / "results.jsonl")
    assert len(ref) == 12 and ref == stripped(tmp_path / "dask" / "results.jsonl")
    assert ref[0]["detector"] == "octo" and ref[0]["sequence"] == [6] and ref[0]["faults"][0]["correct"]
    assert {k: v for k, v in pool.items() if k not in ("wall_time_s", "executor", "flights_per_min")} == \
        {k: v for k, v in dask.items() if k not in ("wall_time_s", "executor", "flights_per_min")}
    assert pool["by_detector"]["octo"] == aggregate(ref)["by_detector"]["octo"]
    assert pool["by_detector"]["oracle"]["latency_s"]["max"] == 0.0  # told at injection, isolated at once

    # an interrupted run: 4 flights missing, the last line cut in the middle
    path = tmp_path / "pool" / "results.jsonl"
    text = path.read_text().splitlines(keepends=True)
    path.write_text("".join(text[:8]) + text[8][:40])
    assert read_results(path)[1] == 1
    rc = cli.main(["campaign", str(spec_file(tmp_path)), "--out", str(tmp_path / "pool"), "--workers", "2",
                   "--resume", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["flights_run"] == 4 and out["flights"] == 12
    assert stripped(path) == ref
    # the campaign wrote its report
    for name in ("report.html", "survival.png", "isolation.png", "latency.png", "outcomes.png"):
        assert (tmp_path / "pool" / name).is_file()


def test_an_existing_campaign_is_not_overwritten_and_resume_refuses_another_spec(tmp_path, capsys):
    out = tmp_path / "c"
    out.mkdir()
    (out / "results.jsonl").write_text('{"id": "x"}\n')
    path = spec_file(tmp_path)
    assert cli.main(["campaign", str(path), "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    (out / "campaign.json").write_text(json.dumps({"spec": {"name": "other"}}))
    assert cli.main(["campaign", str(path), "--out", str(out), "--resume"]) == 2
    assert "another campaign" in capsys.readouterr().err
    assert cli.main(["campaign", str(path), "--out", str(out), "--dask", "nowhere"]) == 2
    assert cli.main(["campaign", "no-such-spec", "--out", str(out)]) == 2
    assert ("shipped campaign specs: airframes-doubles, airframes-singles, compare, observer-partial, "
            "observer-simultaneous, observer-singles, observer-stuck, observer-whole-arm, observer-whole-arm-leg, "
            "observer-whole-arm-wind, "
            "parachute-foresight, "
            "small") in capsys.readouterr().err


def test_a_flight_without_files_has_the_summary_of_one_with_files_to_the_bit(tmp_path):
    import tomllib

    from ftc_service.harness.simulate import run_simulation
    from ftc_service.offline.summary import read_state_csv
    from sitl.plant import Plant
    from sitl.scenario import parse_scenario
    from sitl.truth import StateCsvWriter

    data = tomllib.loads(SHORT_SCENARIO)
    data["faults"] = [{"t_s": 3.0, "motor": 3, "type": "off"}]
    sc = parse_scenario(data)
    with_files = run_simulation(sc, tmp_path / "files")
    without = run_simulation(sc, tmp_path / "none", write_files=False)
    assert not (tmp_path / "none").exists()
    drop = set(WALL_CLOCK_FIELDS)
    assert {k: v for k, v in with_files.items() if k not in drop} == {k: v for k, v in without.items() if k not in drop}
    # the kept columns are the CSV's numbers exactly (rounded as the text rounds them)
    plant = Plant(sc.load_airframe())
    writer = StateCsvWriter(tmp_path / "s.csv", keep=True, chunk_rows=7)
    plant.set_command([0.5] * 8)
    for _ in range(60):
        plant.advance(0.005)
        writer.sample(plant)
    writer.close()
    cols, csv = writer.columns, read_state_csv(tmp_path / "s.csv")
    assert len(csv["t_s"]) == 31
    for name in ("t_s", "z_m", "roll_rad", "pitch_rad", "omega1_rad_s", "thrust8_n"):
        assert cols[name].tolist() == csv[name].tolist(), name


def test_guided_chunks_keep_every_flight_in_order_and_end_with_single_flights():
    from ftc_service.harness.campaign import guided_chunks

    for n, workers in ((1, 2), (7, 2), (80, 2), (1680, 2), (100, 4)):
        tasks = list(range(n))
        chunks = guided_chunks(tasks, workers)  # type: ignore[arg-type]
        assert [t for c in chunks for t in c] == tasks
        sizes = [len(c) for c in chunks]
        assert max(sizes) <= 8 and min(sizes) >= 1
        assert sizes == sorted(sizes, reverse=True)      # smaller towards the end
        assert sizes[-min(n, 2 * workers):] == [1] * min(n, 2 * workers)
