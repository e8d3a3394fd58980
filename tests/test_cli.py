"""The ``ftc`` command: every subcommand of the public contract (DESIGN.md section 3) is there."""

from __future__ import annotations

import argparse

import pytest

from ftc_service import cli


def _choices(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_contract_command_is_registered():
    commands = _choices(cli.build_parser())
    assert set(commands) == {"mixers", "sitl", "inject", "run", "simulate", "demo", "bench"}
    assert set(_choices(commands["mixers"])) == {"build", "show", "list"}
    assert set(_choices(commands["bench"])) == {"allocation", "plant", "loop", "flood", "fuzz"}


@pytest.mark.parametrize("argv", [[], ["fly"], ["bench"], ["mixers", "show"]])
def test_bad_usage_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert "usage: ftc" in capsys.readouterr().err
