"""Sets of failed motors: parsing, validation and canonical naming."""

from __future__ import annotations

from collections.abc import Iterable
from itertools import combinations

from mixers.errors import FaultSetError

__all__ = ["all_fault_sets", "fault_set_key", "parse_fault_set", "validate_fault_set", "FaultSet"]

FaultSet = frozenset[int]


def validate_fault_set(motors: Iterable[int], n_motors: int) -> FaultSet:
    """Return the motors as a frozenset after checking each is 1..``n_motors`` and none repeats.

    ``n_motors`` is the airframe's :attr:`~mixers.airframe.Airframe.n_motors`.
    """
    items = list(motors)
    for m in items:
        if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= n_motors:
            raise FaultSetError(f"motor {m!r} is not a motor number 1-{n_motors}")
    if len(set(items)) != len(items):
        raise FaultSetError(f"motor list {items} repeats a motor")
    return frozenset(items)


def parse_fault_set(text: str, n_motors: int) -> FaultSet:
    """Parse ``"1,3,5"`` (also ``"1&3&5"``, ``"none"`` or ``""`` for no failure)."""
    cleaned = text.strip().lower()
    if cleaned in ("", "none", "nominal", "0", "-"):
        return frozenset()
    parts = [p.strip() for p in cleaned.replace("&", ",").split(",")]
    motors = []
    for p in parts:
        if not (p.isascii() and p.isdigit()):
            raise FaultSetError(
                f"cannot read motor list {text!r}: {p!r} is not a motor number 1-{n_motors} "
                "(write the failed motors separated by commas, e.g. 1,3,5)"
            )
        motors.append(int(p))
    return validate_fault_set(motors, n_motors)


def fault_set_key(failed: Iterable[int]) -> str:
    """Canonical text form: sorted numbers joined by commas; ``""`` for no failure."""
    return ",".join(str(m) for m in sorted(failed))


def all_fault_sets(max_failed: int, n_motors: int) -> list[FaultSet]:
    """Every set of 0..max_failed of ``n_motors`` failed motors, by size then lexicographically."""
    if not 0 <= max_failed <= n_motors - 1:
        raise FaultSetError(f"max_failed must be 0-{n_motors - 1}, got {max_failed}")
    return [frozenset(c) for k in range(max_failed + 1)
            for c in combinations(range(1, n_motors + 1), k)]
