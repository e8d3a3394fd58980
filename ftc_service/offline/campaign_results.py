"""Reading and writing a campaign's ``results.jsonl`` (one JSON object a line).

Lines are appended while the campaign runs; an interrupted run may leave a truncated
last line, which :func:`read_results` drops (and reports) so that ``--resume`` can go on.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ftc_service.offline.campaign_spec import CampaignError

__all__ = ["RESULTS_FILE", "read_results", "write_results"]

RESULTS_FILE = "results.jsonl"


def read_results(path: Path) -> tuple[list[dict[str, Any]], int]:
    """The whole lines of a results.jsonl and how many (0 or 1) truncated last lines were dropped."""
    if not path.is_file():
        return [], 0
    raw = path.read_text(encoding="utf-8").split("\n")
    while raw and not raw[-1].strip():
        raw.pop()
    lines: list[dict[str, Any]] = []
    dropped = 0
    for i, text in enumerate(raw):
        if not text.strip():
            continue
        try:
            lines.append(json.loads(text))
        except json.JSONDecodeError:
            if i == len(raw) - 1:
                dropped = 1  # the run was interrupted while writing it
                continue
            raise CampaignError(f"{path} line {i + 1} is not JSON: the file is damaged; "
                                "move it away and run the campaign again") from None
    return lines, dropped


def write_results(path: Path, lines: Iterable[dict[str, Any]]) -> None:
    """Replace ``path`` with ``lines`` at once (a temporary file renamed over it)."""
    tmp = path.with_suffix(".jsonl.tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        for r in lines:
            fh.write(json.dumps(r) + "\n")
    os.replace(tmp, path)
