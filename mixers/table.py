"""The offline mixer table: one entry per set of failed motors (section III.B).

For every fault set the builder solves the paper's hover problem (18),

    min 1/2 T'T  s.t.  B T = [m g, 0, 0, 0],  lo <= T <= hi,

measures the control authority around hover (:mod:`mixers.controllability`), gives the
set a status, and for sets that can be flown stores a runtime law, the local affine
map from wrench to rotor thrusts around a hover point:

    T(v) = u0 + M (v - v0)

- ``controllable``: the hover wrench is interior to the 4-DOF attainable set (ACAI > 0).
  ``u0`` is the hover solution, M (n x 4) is the minimum-norm inverse of B on the motors
  that are not at a bound at u0 (the QP's local solution).
- ``yaw_sacrificed``: no 4-DOF authority, but [m g, 0, 0] is interior to the attainable
  set of thrust, roll and pitch. ``u0`` meets those three with the yaw torque closest
  to zero (then minimum energy); M (8x3) maps thrust, roll and pitch; the extra
  ``yaw_direction_n`` (T per N m of yaw, in the null space of those three rows) lets the
  runtime allocator get as close to the requested yaw as the bounds allow.
- ``equilibrium_only``: hover is feasible but neither of the above; no law.
- ``uncontrollable``: none of the above; no law.

The table is stored as JSON with sorted keys and 12 significant digits, so building
it twice gives identical bytes; its metadata names the airframe and its content hash,
and :func:`load_table` refuses a table built for another airframe.
"""

from __future__ import annotations

import json
import logging
import re
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from enum import StrEnum
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mixers.airframe import Airframe
from mixers.arrays import BoolArray, FloatArray
from mixers.controllability import acai
from mixers.errors import MixersError, TableError
from mixers.faultset import all_fault_sets, fault_set_key, validate_fault_set
from mixers.problem import AllocationProblem
from mixers.qp import hover_point, linear_range

__all__ = [
    "MixerLaw", "MixerTable", "TableEntry", "build_entry", "build_table", "default_table",
    "load_table", "parse_table", "shipped_table_text", "STATUSES", "TableStatus",
]

log = logging.getLogger(__name__)

_DATA = Path(__file__).resolve().parent / "data"  # the shipped tables (package data)



class TableStatus(StrEnum):
    """What a fault set still allows at hover (the table's classification).

    String-valued, so table files, JSON outputs and comparisons with the plain
    strings keep working.
    """

    CONTROLLABLE = "controllable"          # thrust, roll, pitch and yaw
    YAW_SACRIFICED = "yaw_sacrificed"      # thrust, roll and pitch; yaw is let go
    EQUILIBRIUM_ONLY = "equilibrium_only"  # hover is attainable, no margin to control it
    UNCONTROLLABLE = "uncontrollable"      # hover is not attainable


STATUSES = tuple(s.value for s in TableStatus)
FORMAT = "octo-ftc mixer table"
FORMAT_VERSION = 1
#: Thrust tolerance (active bounds, equality) relative to the nominal hover thrust.
THRUST_TOL = 1e-9
#: ACAI threshold for "interior", relative to the nominal hover thrust.
ACAI_TOL = 1e-6
_SIG_DIGITS = 12


@dataclass(frozen=True)
class MixerLaw:
    """Local affine allocation T(v) = u0_n + M (v - v0) around a hover point.

    Attributes
    ----------
    u0_n : (n,) rotor thrusts at the hover point (N).
    v0 : (4,) wrench B u0_n [N, N m, N m, N m]; its yaw may be non-zero for
        ``yaw_sacrificed`` sets whose zero-yaw hover is infeasible.
    M : (n, 4) for ``controllable`` sets, (n, 3) for ``yaw_sacrificed`` sets (columns
        thrust, roll, pitch): rotor thrust per unit of wrench (N/N, N/(N m)).
    yaw_direction_n : (n,) or None: for ``yaw_sacrificed`` sets, the thrust change per
        N m of yaw that leaves thrust, roll and pitch unchanged (zero if none exists).
    """

    u0_n: FloatArray
    v0: FloatArray
    M: FloatArray
    yaw_direction_n: FloatArray | None = None


@dataclass(frozen=True)
class TableEntry:
    """One fault set of the table.

    Attributes
    ----------
    failed : sorted failed motors (1-based).
    status : one of :data:`STATUSES`.
    hover_thrust_n : (n,) minimum-energy solution of B T = [m g, 0, 0, 0] within the
        bounds, whatever the status; ``None`` where that problem has no solution.
    hover_thrust_ratio : the same divided by the nominal hover thrust, or ``None``.
    acai : available control authority index of the hover wrench (4-DOF), in newtons
        of rotor thrust (wrench scaled by [1, L, L, Kt/(Kf S)]); > 0 means full authority.
    acai_3dof : the same for thrust, roll and pitch only.
    law : the runtime law for ``controllable`` and ``yaw_sacrificed`` sets, else ``None``.
    """

    failed: tuple[int, ...]
    status: TableStatus
    hover_thrust_n: FloatArray | None
    hover_thrust_ratio: FloatArray | None
    acai: float
    acai_3dof: float
    law: MixerLaw | None

    @property
    def key(self) -> str:
        """Canonical text form of the fault set, e.g. ``"2,6"`` (``""`` for none)."""
        return fault_set_key(self.failed)

    def summary(self) -> dict[str, Any]:
        """The JSON object of ``ftc mixers show --json`` (docs/mixers.md, ``ftc mixers show``)."""
        ratio = None if self.hover_thrust_ratio is None else [float(x) for x in self.hover_thrust_ratio]
        return {"failed": list(self.failed), "status": self.status,
                "hover_thrust_ratio": ratio, "acai": float(self.acai)}


def _readonly(a: npt.ArrayLike) -> FloatArray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _mixing_matrix(B: FloatArray, cols: BoolArray) -> FloatArray | None:
    """min-norm inverse of B restricted to the motors ``cols``, as an (n, m) matrix."""
    Bc = B[:, cols]
    if np.linalg.matrix_rank(Bc) < B.shape[0]:
        return None
    M = np.zeros((B.shape[1], B.shape[0]))
    M[cols] = np.linalg.pinv(Bc)
    return M


def _free_motors(p: AllocationProblem, u: FloatArray, tol: float) -> BoolArray:
    return p.healthy & (u > p.lo + tol) & (u < p.hi - tol)


def _controllable_law(p: AllocationProblem, u0: FloatArray, tol: float) -> MixerLaw:
    M = _mixing_matrix(p.B, _free_motors(p, u0, tol))
    if M is None:  # degenerate active set at hover: use every healthy motor
        M = _mixing_matrix(p.B, p.healthy)
    if M is None:
        raise TableError(f"fault set {list(p.failed)}: the healthy motors do not span the wrench")
    return MixerLaw(_readonly(u0), _readonly(p.B @ u0), _readonly(M))


def _yaw_sacrificed_law(p: AllocationProblem, tol: float) -> MixerLaw:
    B3, hover3 = p.B[:3], p.hover[:3]
    yaw_range = linear_range(p.B[3], B3, hover3, p.lo, p.hi)
    if yaw_range is None:
        raise TableError(f"fault set {list(p.failed)}: no hover of thrust, roll and pitch")
    y_lo, y_hi = yaw_range
    y_star = min(max(0.0, y_lo), y_hi)
    u0 = None
    span = max(y_hi - y_lo, 0.0)
    for inward in (0.0, 1e-9, 1e-6):  # an extreme yaw may need a hair of slack for the solver
        y = min(max(y_star, y_lo + inward * span), y_hi - inward * span)
        u0 = hover_point(p.B, np.array([*hover3, y]), p.lo, p.hi, tol)
        if u0 is not None:
            break
    if u0 is None:
        # the yaw range is one point (as many healthy rotors as thrust, roll and pitch: the
        # four equalities are consistent but one too many for the solver) or the solver
        # missed it: the hover of thrust, roll and pitch alone, whose yaw is in the range
        u0 = hover_point(B3, hover3, p.lo, p.hi, tol)
    if u0 is None:
        raise TableError(f"fault set {list(p.failed)}: hover point with yaw {y_star} not found")
    free = _free_motors(p, u0, tol)
    M4 = _mixing_matrix(p.B, free)
    M3: FloatArray | None
    if M4 is not None:
        M3, yaw_dir = M4[:, :3], M4[:, 3]
    else:
        M3 = _mixing_matrix(B3, free)
        if M3 is None:
            M3 = _mixing_matrix(B3, p.healthy)
        if M3 is None:
            raise TableError(f"fault set {list(p.failed)}: the healthy motors do not span "
                             "thrust, roll and pitch")
        M4h = _mixing_matrix(p.B, p.healthy)
        yaw_dir = M4h[:, 3] if M4h is not None else np.zeros(p.B.shape[1])
    return MixerLaw(_readonly(u0), _readonly(p.B @ u0), _readonly(M3), _readonly(yaw_dir))


def build_entry(airframe: Airframe, failed: Iterable[int]) -> TableEntry:
    """Solve, analyse and classify one fault set (see the module docstring)."""
    p = AllocationProblem.of(airframe, failed)
    F = airframe.hover_thrust_n
    tol = THRUST_TOL * F
    hover = hover_point(p.B, p.hover, p.lo, p.hi, tol)
    Bs = p.B / p.scale[:, None]
    Gs = p.hover / p.scale
    a4 = acai(Bs, p.lo, p.hi, Gs)
    a3 = acai(Bs[:3], p.lo, p.hi, Gs[:3])
    law = None
    if a4 > ACAI_TOL * F and hover is not None:
        status = TableStatus.CONTROLLABLE
        law = _controllable_law(p, hover, tol)
    elif a3 > ACAI_TOL * F:
        status = TableStatus.YAW_SACRIFICED
        law = _yaw_sacrificed_law(p, tol)
    elif hover is not None:
        status = TableStatus.EQUILIBRIUM_ONLY
    else:
        status = TableStatus.UNCONTROLLABLE
    return TableEntry(
        failed=p.failed, status=status,
        hover_thrust_n=None if hover is None else _readonly(hover),
        hover_thrust_ratio=None if hover is None else _readonly(hover / F),
        acai=float(a4), acai_3dof=float(a3), law=law,
    )


def _package_version() -> str:
    try:
        from importlib import metadata as importlib_metadata  # (a table build, not a start-up)

        return importlib_metadata.version("octo-ftc")
    except ImportError:  # PackageNotFoundError: not installed
        return "unknown"


class MixerTable:
    """The table of one airframe: entries by fault set, plus its metadata.

    Build with :func:`build_table`, read with :func:`load_table` / :func:`default_table`.
    """

    def __init__(self, airframe_name: str, airframe_hash: str, entries: Iterable[TableEntry],
                 metadata: dict[str, Any], n_motors: int) -> None:
        self.airframe_name = airframe_name
        self.n_motors = n_motors
        self.airframe_hash = airframe_hash
        self.metadata = metadata
        self._entries = {frozenset(e.failed): e for e in entries}

    def entry(self, failed: Iterable[int]) -> TableEntry:
        """The entry of a fault set (any iterable of 1-based motor numbers).

        Raises
        ------
        FaultSetError if a motor number is invalid; TableError if the set is not in
        the table (it was built with a smaller ``max_failed``).
        """
        fs = validate_fault_set(failed, self.n_motors)
        try:
            return self._entries[fs]
        except KeyError:
            raise TableError(
                f"fault set {sorted(fs)} is not in the table of {self.airframe_name!r} "
                f"(built for up to {self.metadata.get('max_failed')} failed motors; "
                f"rebuild with `ftc mixers build --max-failed {self.n_motors - 1}`)"
            ) from None

    def __contains__(self, failed: Iterable[int]) -> bool:
        return frozenset(failed) in self._entries

    def __iter__(self) -> Iterator[TableEntry]:
        return iter(sorted(self._entries.values(), key=lambda e: (len(e.failed), e.failed)))

    def __len__(self) -> int:
        return len(self._entries)

    def counts(self) -> dict[str, int]:
        """Number of entries per status (every status present, possibly 0)."""
        c = Counter(str(e.status) for e in self._entries.values())
        return {s: c.get(s, 0) for s in STATUSES}

    def check_airframe(self, airframe: Airframe) -> None:
        """Raise :class:`TableError` unless this table was built for ``airframe``."""
        if airframe.content_hash != self.airframe_hash:
            raise TableError(
                f"mixer table was built for airframe {self.airframe_name!r} "
                f"(hash {self.airframe_hash[:12]}), not for {airframe.name!r} "
                f"(hash {airframe.content_hash[:12]}); rebuild it with "
                f"`ftc mixers build --airframe {airframe.name}`"
            )

    # ----- serialisation ------------------------------------------------------
    def to_json(self) -> str:
        """Deterministic JSON text (sorted keys, 12 significant digits, no timestamp)."""
        doc = {"metadata": self.metadata, "entries": [_entry_to_dict(e) for e in self]}
        text = json.dumps(doc, sort_keys=True, indent=1, allow_nan=False)
        return _NUMBER_LIST.sub(lambda m: "[" + " ".join(m.group(1).split()) + "]", text) + "\n"

    def save(self, path: str | Path) -> None:
        """Write :meth:`to_json` to ``path``."""
        Path(path).write_text(self.to_json(), encoding="utf-8")


_NUMBER_LIST = re.compile(r"\[((?:\s*(?:-?[0-9][0-9.eE+-]*|null),?)+\s*)\]")


def _num(x: float, scale: float = 1.0) -> float:
    x = float(x)
    if abs(x) < 1e-11 * scale:
        return 0.0
    return float(f"{x:.{_SIG_DIGITS}g}")


def _vec(a: FloatArray | None) -> list[float] | None:
    if a is None:
        return None
    scale = max(1.0, float(np.abs(a).max(initial=0.0)))
    return [_num(x, scale) for x in np.ravel(a)]


def _mat(a: FloatArray) -> list[list[float]]:
    scale = max(1.0, float(np.abs(a).max(initial=0.0)))
    return [[_num(x, scale) for x in row] for row in a]


def _entry_to_dict(e: TableEntry) -> dict[str, Any]:
    law = None
    if e.law is not None:
        law = {"u0_n": _vec(e.law.u0_n), "v0": _vec(e.law.v0), "M": _mat(e.law.M),
               "yaw_direction_n": _vec(e.law.yaw_direction_n)}
    return {"failed": list(e.failed), "status": e.status, "acai": _num(e.acai),
            "acai_3dof": _num(e.acai_3dof), "hover_thrust_n": _vec(e.hover_thrust_n),
            "hover_thrust_ratio": _vec(e.hover_thrust_ratio), "law": law}


def _motor_count(entries: list[dict[str, Any]]) -> int:
    """n of a table file: the length of its per-motor arrays (the file does not name it)."""
    for d in entries:
        if d.get("hover_thrust_n") is not None:
            return len(d["hover_thrust_n"])
    raise TableError("no entry has hover thrusts: cannot tell the number of motors")


def _entry_from_dict(d: dict[str, Any], n: int) -> TableEntry:
    def arr(x: npt.ArrayLike | None, shape: tuple[int, ...]) -> FloatArray:
        if x is None:
            raise TableError(f"table entry {d.get('failed')}: array missing, expected shape {shape}")
        a = _readonly(x)
        if a.shape != shape:
            raise TableError(f"table entry {d.get('failed')}: array of shape {a.shape}, expected {shape}")
        if not np.isfinite(a).all():
            raise TableError(f"table entry {d.get('failed')}: array with NaN or infinite values")
        return a

    def optional_arr(x: npt.ArrayLike | None, shape: tuple[int, ...]) -> FloatArray | None:
        return None if x is None else arr(x, shape)

    failed = tuple(sorted(validate_fault_set(d["failed"], n)))
    status = d["status"]
    if status not in STATUSES:
        raise TableError(f"table entry {list(failed)}: unknown status {status!r}")
    law = None
    if d["law"] is not None:
        ld = d["law"]
        ncols = 4 if status == "controllable" else 3
        law = MixerLaw(arr(ld["u0_n"], (n,)), arr(ld["v0"], (4,)),
                       arr(ld["M"], (n, ncols)), optional_arr(ld.get("yaw_direction_n"), (n,)))
    elif status in ("controllable", "yaw_sacrificed"):
        raise TableError(f"table entry {list(failed)}: status {status} but no law")
    return TableEntry(failed, TableStatus(status), optional_arr(d["hover_thrust_n"], (n,)),
                      optional_arr(d["hover_thrust_ratio"], (n,)), float(d["acai"]),
                      float(d["acai_3dof"]), law)


def build_table(airframe: Airframe, max_failed: int | None = None) -> MixerTable:
    """Build the table of every fault set of 0..``max_failed`` motors (default ``n - 1``:
    all 2^n - 1 sets, as shipped; 255 for the octorotor, 163 of them for 4)."""
    if max_failed is None:
        max_failed = airframe.n_motors - 1
    entries = [build_entry(airframe, fs) for fs in all_fault_sets(max_failed, airframe.n_motors)]
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "airframe": {"name": airframe.name, "content_hash": airframe.content_hash},
        "bounds": {"min_thrust_n": _num(airframe.min_thrust_n),
                   "max_thrust_n": _num(airframe.max_thrust_n),
                   "hover_thrust_n": _num(airframe.hover_thrust_n),
                   "failed_thrust_n": 0.0},
        "max_failed": max_failed,
        "solver": {"hover": "qpsolvers + clarabel, polished on the active set",
                   "yaw_range": "scipy linprog (highs)",
                   "acai": "zonotope facets (Du et al., JGCD 2015)"},
        "tolerances": {"thrust_rel": THRUST_TOL, "acai_rel": ACAI_TOL},
        "units": {"thrust": "N, isolated rotor thrust T_i = Kf S omega_i^2",
                  "wrench": "[thrust N, roll N m, pitch N m, yaw N m]",
                  "acai": "N: wrench scaled by [1, L, L, Kt/(Kf S)]",
                  "hover_thrust_ratio": "T_i / bounds.hover_thrust_n"},
        "package_version": _package_version(),
    }
    return MixerTable(airframe.name, airframe.content_hash, entries, meta, airframe.n_motors)


def parse_table(text: str, source: str = "<text>", airframe: Airframe | None = None) -> MixerTable:
    """Read a table from its JSON text; see :func:`load_table`."""
    try:
        doc = json.loads(text)
        meta = doc["metadata"]
        if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
            raise TableError(f"{source} is not an octo-ftc mixer table (format "
                             f"{meta.get('format')!r} version {meta.get('format_version')!r})")
        n = _motor_count(doc["entries"])
        entries = [_entry_from_dict(d, n) for d in doc["entries"]]
        table = MixerTable(meta["airframe"]["name"], meta["airframe"]["content_hash"], entries, meta, n)
    except TableError:
        raise
    except (ValueError, KeyError, TypeError, AttributeError, MixersError) as err:
        raise TableError(f"cannot read mixer table {source}: {type(err).__name__}: {err}") from None
    if airframe is not None:
        table.check_airframe(airframe)
    return table


def load_table(path: str | Path, airframe: Airframe | None = None) -> MixerTable:
    """Load a table written by :meth:`MixerTable.save` / ``ftc mixers build``.

    Raises
    ------
    TableError
        If the file is missing or malformed, or ``airframe`` is given and the table
        was built for another airframe (content hash mismatch).
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise TableError(f"cannot read mixer table {path}: {err.strerror}") from None
    except UnicodeDecodeError as err:
        raise TableError(f"cannot read mixer table {path}: not UTF-8 text ({err.reason})") from None
    return parse_table(text, str(path), airframe)


def shipped_table_text(name: str) -> str | None:
    """Text of the table shipped as ``mixers/data/<name>.json``, or ``None``."""
    res = _DATA / f"{name}.json"
    return res.read_text(encoding="utf-8") if res.is_file() else None


@lru_cache(maxsize=8)
def _default_table(airframe: Airframe) -> MixerTable:
    text = shipped_table_text(airframe.name)
    if text is not None:
        table = parse_table(text, f"mixers/data/{airframe.name}.json")
        if table.airframe_hash == airframe.content_hash:
            return table
        log.warning("shipped mixer table of %r was built for other airframe parameters; "
                    "building the table in memory", airframe.name)
    return build_table(airframe)


def default_table(airframe: Airframe) -> MixerTable:
    """The shipped table of ``airframe`` (hash checked), or one built in memory.

    A table is built (about a second, and with scipy and clarabel) when none is shipped for this airframe name or
    the shipped one was built for different parameters. Results are cached.
    """
    return _default_table(airframe)
