"""Static types: mypy finds no error in the packages (pyproject.toml's ``[tool.mypy]``).

The configuration names the packages to check, the strict flags for ``mixers`` and the
core's detector and allocator interfaces, and the third-party libraries without type
information; docs/architecture.md ("Types") explains it. mypy's cache lives in the
repository's ``.mypy_cache``, so a second run takes seconds (a first one, in a fresh
clone, about 20 s of one core: tests/conftest.py starts it beside the first tests).
"""

from __future__ import annotations

import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"mixers", "sitl", "ftc_service", "ftc_link"}

pytestmark = pytest.mark.timeout(240)


def test_the_configuration_names_every_package_and_the_strict_modules() -> None:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]
    assert set(config["files"]) == PACKAGES
    strict = [o for o in config["overrides"] if o.get("disallow_untyped_defs")]
    strict_modules = {m for o in strict for m in o["module"]}
    assert {"mixers.*", "ftc_service.control.detectors.*", "ftc_service.control.allocation"} <= strict_modules
    # a global `strict = true` would check every module strictly (mypy applies it globally
    # even inside an override), not the ones named
    assert "strict" not in config and all("strict" not in o for o in config["overrides"])


def test_mypy_finds_no_error(mypy_process: subprocess.Popen | None) -> None:
    # no paths: mypy checks the configuration's `files`, every package; started beside the
    # first tests (tests/conftest.py), else here
    from conftest import MYPY_ARGV

    if mypy_process is None:
        mypy_process = subprocess.Popen(MYPY_ARGV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = mypy_process.communicate(timeout=220)
    except subprocess.TimeoutExpired:
        mypy_process.kill()
        raise
    assert mypy_process.returncode == 0, f"mypy exited {mypy_process.returncode}:\n{out}"
