"""``ftc mixers build|show|list`` and ``ftc bench allocation`` through the real parser."""

from __future__ import annotations

import json

import pytest

from ftc_service.cli import main
from mixers.airframe import load_airframe
from mixers.table import shipped_table_text


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_show_json_has_exactly_the_contract_fields(capsys):
    code, out, _ = run(capsys, "mixers", "show", "1,3,5", "--json")
    assert code == 0
    doc = json.loads(out)
    assert set(doc) == {"failed", "status", "hover_thrust_ratio", "acai"}
    assert doc["failed"] == [1, 3, 5] and doc["status"] == "controllable"
    assert doc["hover_thrust_ratio"] == [0.0, 1.5, 0.0, 2.5, 0.0, 1.5, 1.0, 1.5]
    assert doc["acai"] > 0
    code, out, _ = run(capsys, "mixers", "show", "1&4&8", "--json")
    assert json.loads(out) == {"failed": [1, 4, 8], "status": "yaw_sacrificed",
                               "hover_thrust_ratio": None, "acai": pytest.approx(json.loads(out)["acai"])}
    assert json.loads(out)["acai"] < 0


def test_show_text_puts_the_paper_beside_ours(capsys):
    code, out, _ = run(capsys, "mixers", "show", "1,6")
    assert code == 0
    assert "status: controllable" in out
    ours = next(line for line in out.splitlines() if line.strip().startswith("ours"))
    paper = next(line for line in out.splitlines() if line.strip().startswith("paper"))
    assert ours.split()[1:9] == ["0.00", "1.33", "1.33", "1.33", "1.33", "0.00", "1.33", "1.33"]
    assert paper.split()[1:9] == ours.split()[1:9] and "[Table II]" in paper
    _, out, _ = run(capsys, "mixers", "show", "2,4,6")
    assert "Table III (1&3&5, by symmetry)" in out
    _, out, _ = run(capsys, "mixers", "show", "1,2,3")
    assert "paper  no solution" in out and "uncontrollable" in out


@pytest.mark.parametrize("motors", ["1,9", "0,1", "1,1", "a,b", "1;3", "12"])
def test_invalid_motor_lists_exit_2(capsys, motors):
    code, out, err = run(capsys, "mixers", "show", motors)
    assert code == 2 and out == ""
    assert err.startswith("ftc mixers: ") and ("motor" in err)


def test_list_json_and_status_filter(capsys):
    code, out, _ = run(capsys, "mixers", "list", "--json")
    docs = json.loads(out)
    assert code == 0 and len(docs) == 255
    assert all(set(d) == {"failed", "status", "hover_thrust_ratio", "acai"} for d in docs)
    code, out, _ = run(capsys, "mixers", "list", "--status", "controllable")
    lines = out.strip().splitlines()
    assert len(lines) == 35 + 1
    assert all(" controllable " in line for line in lines[:-1])
    assert lines[-1] == ("255 fault sets: controllable 35, yaw_sacrificed 46, "
                         "equilibrium_only 14, uncontrollable 160")
    with pytest.raises(SystemExit) as exc:
        main(["mixers", "list", "--status", "flying"])
    assert exc.value.code == 2


def test_build_writes_the_shipped_bytes(tmp_path, capsys):
    out_file = tmp_path / "t.json"
    code, out, _ = run(capsys, "mixers", "build", "--out", str(out_file), "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["fault_sets"] == 255 and doc["counts"]["controllable"] == 35
    assert out_file.read_text() == shipped_table_text("coax_octo_paper")
    # the built file is then usable with --table, and refused for another airframe
    code, out, _ = run(capsys, "mixers", "show", "6", "--table", str(out_file), "--json")
    assert code == 0 and json.loads(out)["status"] == "controllable"
    code, _, err = run(capsys, "mixers", "show", "6", "--table", str(out_file),
                       "--airframe", "coax_octo_interference")
    assert code == 2 and "rebuild" in err


def test_build_from_an_airframe_file_and_errors(tmp_path, capsys):
    from importlib import resources

    src = (resources.files("mixers") / "airframes" / "coax_octo_paper.toml").read_text()
    af_file = tmp_path / "mine.toml"
    af_file.write_text(src.replace('name = "coax_octo_paper"', 'name = "mine"'))
    code, out, _ = run(capsys, "mixers", "build", "--airframe", str(af_file),
                       "--out", str(tmp_path / "mine.json"), "--max-failed", "2")
    assert code == 0 and "37 fault sets of mine" in out
    code, _, err = run(capsys, "mixers", "build", "--airframe", "nope")
    assert code == 2 and "unknown airframe" in err
    code, _, err = run(capsys, "mixers", "build", "--max-failed", "8", "--out", "-")
    assert code == 2 and "--max-failed" in err
    code, _, err = run(capsys, "mixers", "list", "--table", str(tmp_path / "none.json"))
    assert code == 2 and "cannot read mixer table" in err


def test_show_beyond_the_table_is_computed(capsys, tmp_path):
    code, out, _ = run(capsys, "mixers", "show", "1,2,3,4,5")
    assert code == 0 and "computed now" not in out and "uncontrollable" in out
    small = tmp_path / "small.json"
    assert run(capsys, "mixers", "build", "--max-failed", "2", "--out", str(small))[0] == 0
    code, out, _ = run(capsys, "mixers", "show", "1,2,3,4,5", "--table", str(small))
    assert code == 0 and "not in the table, computed now" in out and "uncontrollable" in out


def test_bench_allocation_prints_json(capsys):
    code, out, err = run(capsys, "bench", "allocation", "--calls", "20", "--seed", "3")
    assert code == 0 and "fault set" in err
    doc = json.loads(out)
    assert doc["calls"] == 20 and doc["fault_sets"]["4"] == [2, 4, 6, 8]
    for name in ("table", "qp[daqp]", "qp[quadprog]", "qp[clarabel]", "best_effort", "paper"):
        for k in ("0", "1", "2", "3", "4", "all"):
            stats = doc["allocators"][name][k]
            assert 0 < stats["median_us"] <= stats["p99_us"]
    for name in ("table", "qp[daqp]", "qp[quadprog]", "qp[clarabel]"):
        assert doc["allocators"][name]["4"]["max_wrench_error_n"] < 1e-6
    assert set(doc["qp_table_ratio"]) == {"0", "1", "2", "3", "4", "all"}
    assert doc["table_build_s"] > 0 and doc["table_fault_sets"] == 255
    code, _, _ = run(capsys, "bench", "allocation", "--calls", "1")
    assert code == 2


def test_airframe_shipped_names_are_accepted(capsys):
    af = load_airframe("coax_octo_interference")
    code, out, _ = run(capsys, "mixers", "show", "none", "--airframe", af.name, "--json")
    assert code == 0 and json.loads(out)["hover_thrust_ratio"] == [1.0] * 8


def test_bad_airframe_file_exits_2_naming_the_field(tmp_path, capsys):
    from importlib import resources

    src = (resources.files("mixers") / "airframes" / "coax_octo_paper.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace("mass_kg = 1.6", "mass_kg = -1.6"))
    for argv in (["mixers", "show", "6", "--airframe", str(bad)], ["mixers", "list", "--airframe", str(bad)],
                 ["mixers", "build", "--airframe", str(bad), "--out", str(tmp_path / "t.json")]):
        code, out, err = run(capsys, *argv)
        assert code == 2 and out == "", argv
        assert "body.mass_kg: Input should be greater than 0" in err, err
    assert not (tmp_path / "t.json").exists()
