"""Test configuration.

- Under CI (CI=true) hypothesis draws the same examples every run, so a green or red run
  can be reproduced; locally it explores new examples each run.
- The type check (tests/test_types.py::test_mypy_finds_no_error) starts beside the first
  tests when it is among the tests to run: a first mypy run (no ``.mypy_cache``, as in a
  fresh clone) takes about 20 s of one core, which the suite spent waiting before. It runs
  at the lowest priority (nice 19), so it takes only what the tests leave of the CPUs and
  cannot disturb the real-time tests; the test then waits for its verdict.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

ROOT = Path(__file__).resolve().parents[1]
MYPY_ARGV = [sys.executable, "-m", "mypy", "--no-color-output"]   # the configuration's `files`: every package
_background: dict[str, subprocess.Popen] = {}


def _lowest_priority() -> None:
    os.nice(19)


def pytest_collection_finish(session: pytest.Session) -> None:
    if session.config.option.collectonly:
        return
    if any(item.path.name == "test_types.py" and item.name == "test_mypy_finds_no_error" for item in session.items):
        _background["mypy"] = subprocess.Popen(MYPY_ARGV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                               text=True, preexec_fn=_lowest_priority)


def pytest_sessionfinish(session: pytest.Session) -> None:
    proc = _background.pop("mypy", None)
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.communicate()


@pytest.fixture
def mypy_process() -> subprocess.Popen | None:
    """The type check started at collection (pytest_collection_finish), or None."""
    return _background.get("mypy")
