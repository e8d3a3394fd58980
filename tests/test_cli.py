"""The ``ftc`` command: every subcommand of the public contract (README.md) is there."""

from __future__ import annotations

import argparse

import pytest

from ftc_service import cli


def _choices(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_contract_command_is_registered():
    commands = _choices(cli.build_parser())
    assert set(commands) == {"mixers", "sitl", "inject", "run", "simulate", "demo", "bench",
                             "keygen", "campaign", "report", "ardupilot"}
    assert set(_choices(commands["mixers"])) == {"build", "show", "list", "export-ardupilot"}
    assert set(_choices(commands["bench"])) == {"allocation", "plant", "loop", "flood", "fuzz", "reconfigure", "restart",
                                                "detect", "campaign", "simulate", "arm-loss", "standin", "holdout"}


def test_a_command_registers_only_its_own_module():
    # ftc run must not import the SITL or the harness (start-up time of a restart in flight)
    only_run = cli.build_parser(["run", "--help"])
    assert set(_choices(only_run)) == {"run"}
    assert set(_choices(cli.build_parser(["--help"]))) == set(cli.COMMANDS)


@pytest.mark.parametrize("argv", [[], ["fly"], ["bench"], ["mixers", "show"]])
def test_bad_usage_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert "usage: ftc" in capsys.readouterr().err


def test_keygen_writes_a_key_keeps_it_on_request_and_refuses_bad_files(tmp_path, capsys):
    from ftc_link.signing import load_key_file

    key = tmp_path / "keys" / "rig.key"
    assert cli.main(["keygen", str(key)]) == 0
    assert oct(key.stat().st_mode & 0o777) == "0o600" and len(load_key_file(key)) == 32
    first = key.read_text()
    assert cli.main(["keygen", str(key)]) == 2  # never overwritten by accident
    assert cli.main(["keygen", str(key), "--if-missing"]) == 0 and key.read_text() == first
    assert cli.main(["keygen", str(key), "--force"]) == 0 and key.read_text() != first
    (tmp_path / "bad.key").write_text("two words\n")
    assert cli.main(["keygen", str(tmp_path / "bad.key"), "--if-missing"]) == 2
    assert cli.main(["keygen", str(tmp_path / "file"), "--force"]) == 0
    assert cli.main(["keygen", str(tmp_path / "file" / "under-a-file.key")]) == 2
    err = capsys.readouterr().err
    assert "one word" in err and "cannot write" in err and "Traceback" not in err


@pytest.mark.parametrize("columns", ["100", "61", "", "x"])
def test_the_help_is_as_wide_as_argparse_makes_it_without_importing_shutil(columns, monkeypatch):
    """`ftc`'s parsers format help for the terminal's width as argparse's own formatter does
    (COLUMNS, else the terminal, else 80), but find it without :mod:`shutil`."""
    monkeypatch.setenv("COLUMNS", columns)
    ours = cli.build_parser(["run"])._subparsers._group_actions[0].choices["run"]  # type: ignore[union-attr]
    assert ours.formatter_class is cli._HelpFormatter
    assert ours._get_formatter()._width == argparse.HelpFormatter("ftc run")._width
