"""Test configuration: under CI (CI=true) hypothesis draws the same examples every run,
so a green or red run can be reproduced; locally it explores new examples each run."""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
