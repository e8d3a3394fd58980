"""Ground-truth logs of a run: ``truth.jsonl`` (events) and ``state.csv`` (100 Hz state).

Both :mod:`sitl.endpoint` (``ftc sitl --log-dir``) and ``ftc simulate`` write them
through :class:`RunLogs`, so the two kinds of run can be compared line for line.
"""

from __future__ import annotations

__all__ = ["RunLogs", "StateColumns", "StateCsvWriter", "TruthLog", "format_rows", "parse_back", "read_truth",
           "state_columns"]

import functools
import json
import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np
from numba import njit

from sitl.plant import Plant

TRUTH_FILE = "truth.jsonl"
STATE_FILE = "state.csv"

_BODY_COLUMNS = ["t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s",
                 "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s"]


def state_columns(n_motors: int) -> list[str]:
    """The columns of state.csv (:meth:`sitl.plant.Plant.state_row`) for ``n_motors`` rotors."""
    return (_BODY_COLUMNS + [f"omega{i}_rad_s" for i in range(1, n_motors + 1)]
            + [f"thrust{i}_n" for i in range(1, n_motors + 1)])


def _columns_of_row(row_len: int) -> list[str]:
    """The columns of a state row of ``row_len`` values (13 + 2 n: its rotor count n)."""
    return state_columns((row_len - len(_BODY_COLUMNS)) // 2)


class TruthLog:
    """Append truth records (dicts with ``t_s`` and ``kind``) to a JSONL file, flushed per line.

    An instance is a plant listener: ``plant.add_listener(TruthLog(path))``.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] | None = self.path.open("w", encoding="utf-8")

    def __call__(self, record: dict[str, Any]) -> None:
        self.write(record)

    def write(self, record: dict[str, Any]) -> None:
        if self._fh is None:
            return
        self._fh.write(json.dumps(record) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None




@functools.lru_cache(maxsize=None)
def _row_format(n_columns: int) -> str:
    """One row of state.csv: time to 0.1 ms, every other value to 9 significant digits."""
    return "%.4f," + ",".join(["%.9g"] * (n_columns - 1)) + "\n"

# ----- the same text and values, compiled ---------------------------------------------
# speed: 5-7 % of ftc simulate fault-free-10min, 3.5 % of paper-iros2015 (bench 2026-12-23)
# Python formats a float correctly rounded from its exact binary value. Scaled to 9
# integer digits by exact powers of ten (10**22 at most per IEEE operation, each off by
# at most 0.5 ulp: under 15 of them, < 1e-6 in all at 1e9), a value rounds to the same
# integer of 9 (or 4 decimal) digits unless its fraction lies within _TIE_MARGIN of one
# half: those values (and huge ones, inf and NaN) are left to Python, every other one
# gets exactly Python's text. Where one operation scales (exponents -14..29), the
# integer times or divided by an exact power of ten is again one correctly rounded
# operation: float() of that text, to the bit (parse_back leaves the rest to Python).
_POW10 = np.array([10.0 ** k for k in range(23)])    # exact doubles (a constant in the kernels)
_TIE_MARGIN = 1e-5
_TEN = np.uint64(10)
_MAX_G9 = 1e30
_MAX_F4 = 1e11


@njit(cache=True)
def _scaled(a, k):  # pragma: no cover - compiled
    """a * 10**k in steps of exact powers of ten (k >= -22)."""
    if k < 0:
        return a / _POW10[-k]
    while k > 22:
        a *= _POW10[22]
        k -= 22
    return a * _POW10[k]


@njit(cache=True)
def _g9_digits(v):  # pragma: no cover - compiled
    """(9-digit integer, decimal exponent, ok) of ``'%.9g' % v`` for a finite non-zero v."""
    a = abs(v)
    if not (a > 0.0 and a < _MAX_G9):
        return 0, 0, False
    x = int(math.floor(math.log10(a)))
    s = 0.0
    for _ in range(3):
        s = _scaled(a, 8 - x)
        if s < 1e8:
            x -= 1
        elif s >= 1e9:
            x += 1
        else:
            break
    if not (s >= 1e8 and s < 1e9):
        return 0, 0, False
    whole = math.floor(s)
    frac = s - whole
    if abs(frac - 0.5) <= _TIE_MARGIN:
        return 0, 0, False
    n = int(whole) + (1 if frac > 0.5 else 0)
    if n == 1000000000:
        n = 100000000
        x += 1
    return n, x, True


@njit(cache=True)
def _f4_units(v):  # pragma: no cover - compiled
    """(|v| in 1e-4 units, ok) of ``'%.4f' % v``."""
    a = abs(v)
    if not a < _MAX_F4:
        return 0, False
    s = a * 1e4
    whole = math.floor(s)
    frac = s - whole
    if abs(frac - 0.5) <= _TIE_MARGIN:
        return 0, False
    return int(whole) + (1 if frac > 0.5 else 0), True


@njit(cache=True)
def _put_int(n, width, buf, p):  # pragma: no cover - compiled
    """Write n >= 0 in decimal, zero-padded to ``width`` digits; returns the new position."""
    m = 1
    bound = 10
    while n >= bound:
        m += 1
        bound *= 10
    m = max(m, width)
    for i in range(m):
        buf[p + m - 1 - i] = 48 + n % 10
        n //= 10
    return p + m


@njit(cache=True)
def _put_g9(v, buf, p, dig):  # pragma: no cover - compiled
    """Write ``'%.9g' % v`` at ``buf[p]``; returns the new position, or -1 (leave it to Python)."""
    neg = math.copysign(1.0, v) < 0.0
    if v == 0.0:
        if neg:
            buf[p] = 45
            p += 1
        buf[p] = 48
        return p + 1
    n, x, ok = _g9_digits(v)
    if not ok:
        return -1
    u = np.uint64(n)         # 9 digits (unsigned: // and % by 10 are a multiply, not a floor division)
    for i in range(8, -1, -1):
        q = u // _TEN
        dig[i] = u - q * _TEN
        u = q
    m = 9
    while dig[m - 1] == 0:   # %g drops trailing zeros (the leading digit is not 0)
        m -= 1
    if neg:
        buf[p] = 45
        p += 1
    if -4 <= x < 9:          # fixed notation
        if x >= 0:
            for i in range(x + 1):
                buf[p] = 48 + (dig[i] if i < m else 0)
                p += 1
            if m > x + 1:
                buf[p] = 46
                p += 1
                for i in range(x + 1, m):
                    buf[p] = 48 + dig[i]
                    p += 1
        else:
            buf[p] = 48
            buf[p + 1] = 46
            p += 2
            for i in range(-x - 1):
                buf[p] = 48
                p += 1
            for i in range(m):
                buf[p] = 48 + dig[i]
                p += 1
        return p
    buf[p] = 48 + dig[0]     # d.ddde+XX
    p += 1
    if m > 1:
        buf[p] = 46
        p += 1
        for i in range(1, m):
            buf[p] = 48 + dig[i]
            p += 1
    buf[p] = 101
    buf[p + 1] = 45 if x < 0 else 43
    return _put_int(abs(x), 2, buf, p + 2)


@njit(cache=True)
def _put_f4(v, buf, p):  # pragma: no cover - compiled
    """Write ``'%.4f' % v`` at ``buf[p]``; returns the new position, or -1 (leave it to Python)."""
    n, ok = _f4_units(v)
    if not ok:
        return -1
    if math.copysign(1.0, v) < 0.0:
        buf[p] = 45
        p += 1
    p = _put_int(n // 10000, 1, buf, p)
    buf[p] = 46
    return _put_int(n % 10000, 4, buf, p + 1)


@njit(cache=True)
def format_rows(rows, buf, ends):  # pragma: no cover - compiled
    """Write rows (n, columns) as state.csv lines (``_row_format``) into ``buf`` (uint8).

    ``ends[i]`` is the end of row i's text; a row whose text the kernel cannot be sure
    of is left empty with ``ends[i] = -1 - start`` (the caller formats it). Returns the
    end of the text.
    """
    dig = np.zeros(9, dtype=np.int64)
    p = 0
    for r in range(rows.shape[0]):
        start = p
        p = _put_f4(rows[r, 0], buf, p)
        for c in range(1, rows.shape[1]):
            if p < 0:
                break
            buf[p] = 44
            p = _put_g9(rows[r, c], buf, p + 1, dig)
        if p < 0:
            ends[r] = -1 - start
            p = start
        else:
            buf[p] = 10
            p += 1
            ends[r] = p
    return p


@njit(cache=True)
def parse_back(values, fixed4, out, ok):  # pragma: no cover - compiled
    """``float('%.4f' % v)`` (``fixed4``) or ``float('%.9g' % v)`` of each value into ``out``.

    ``ok[i]`` is False where the value is left to Python.
    """
    for i in range(values.shape[0]):
        v = values[i]
        ok[i] = True
        if v == 0.0:
            out[i] = v
            continue
        if fixed4:
            n, good = _f4_units(v)
            y = n / 1e4
        else:
            n, x, good = _g9_digits(v)
            good = good and x >= -14       # 10**(8 - x) exact
            y = n * _POW10[x - 8] if x >= 8 else n / _POW10[min(8 - x, 22)]
        if not good:
            ok[i] = False
            continue
        out[i] = -y if v < 0.0 else y


def _max_row_bytes(n_columns: int) -> int:
    """At least the longest line format_rows writes: "-12345678901.2345", then a
    ",-0.000123456789" per other column, and the newline."""
    return 18 + 16 * n_columns


def _format_rows(rows: list[list[float]]) -> str:
    """``_row_format % tuple(row)`` of every row (of one length), joined: compiled, Python
    for the rows it leaves."""
    fmt = _row_format(len(rows[0])) if rows else ""
    block = np.array(rows, dtype=float)
    if block.ndim != 2:
        return "".join([fmt % tuple(r) for r in rows])
    buf = np.empty(len(rows) * _max_row_bytes(block.shape[1]), dtype=np.uint8)
    ends = np.empty(len(rows), dtype=np.int64)
    end = format_rows(block, buf, ends)
    if ends.min() >= 0:
        return buf[:end].tobytes().decode("ascii")
    parts, start = [], 0
    for row, stop in zip(rows, ends.tolist()):
        if stop < 0:
            parts.append(fmt % tuple(row))
        else:
            parts.append(buf[start:stop].tobytes().decode("ascii"))
            start = stop
    return "".join(parts)


def _column_as_written(rows: list[list[float]], i: int) -> np.ndarray:
    """Column ``i`` of ``rows`` as ``float(text)`` of its state.csv text (compiled, Python where it leaves)."""
    fmt = "%.4f" if i == 0 else "%.9g"
    values = np.array([r[i] for r in rows], dtype=float)
    out = np.empty_like(values)
    ok = np.empty(len(values), dtype=np.bool_)
    parse_back(values, i == 0, out, ok)
    for j in np.flatnonzero(~ok).tolist():
        out[j] = float(fmt % rows[j][i])
    return out


class StateColumns(Mapping[str, np.ndarray]):
    """The columns of the rows a :class:`StateCsvWriter` sampled, as ``state.csv`` holds them.

    Each value is rounded exactly as the CSV text rounds it (``float()`` of that text,
    which :func:`parse_back` computes without the text), so a summary computed from
    these columns equals one computed from the file, to the bit. Columns are built
    when first asked for.
    """

    def __init__(self, rows: list[list[float]], names: list[str]) -> None:
        self._rows = rows
        self._names = names
        self._cache: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._cache:
            i = self._names.index(name)  # ValueError -> KeyError below
            self._cache[name] = _column_as_written(self._rows, i)
        return self._cache[name]

    def __contains__(self, name: object) -> bool:
        return name in self._names

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


class StateCsvWriter:
    """Write the true state at a fixed rate (default 100 Hz) of simulated time.

    Call :meth:`sample` after every ``plant.advance``: it takes one row each time the
    plant's time has reached the next multiple of ``1 / rate_hz`` (rows are the state
    at the sampling call, so with a control period dividing 10 ms the times are exact).

    Rows are formatted and appended ``chunk_rows`` at a time (:func:`format_rows`
    writes ``_row_format``'s text for a whole chunk, a buffered write per chunk):
    per-value formatting was about a third of an ``ftc simulate`` run. ``path=None``
    writes no file; with ``keep=True`` the rows also stay in memory for
    :attr:`columns` (the summary reads them from there). The columns follow from the
    first row's length (13 + 2 n values for n rotors): the header is written with it.
    """

    def __init__(self, path: Path | None, rate_hz: float = 100.0, *, keep: bool = False,
                 chunk_rows: int = 25) -> None:
        self.path = Path(path) if path is not None else None
        self._fh: IO[str] | None = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("w", encoding="utf-8", newline="")
        self.names: list[str] | None = None      # the columns, from the first row
        self._period_ns = round(1e9 / rate_hz)
        self._next_ns = 0
        self._last_next_ns = 0
        self._chunk_rows = max(1, int(chunk_rows))
        self._pending: list[list[float]] = []
        self._kept: list[list[float]] | None = [] if keep or self.path is None else None
        self._open = True

    def sample(self, plant: Plant) -> None:
        if self.due(plant.t_s):
            self.take(plant.state_row())

    def due(self, t_s: float) -> bool:
        """Is a row due when the plant's time is ``t_s``? If so, the next one is booked after it.

        (:meth:`sample` asks it; so does :meth:`sitl.plant.Plant.lockstep`, which computes
        the row itself and hands it to :meth:`take`, or calls :meth:`undo_due` if it does not.)
        """
        if not self._open:
            return False
        t_ns = round(t_s * 1e9)
        if t_ns < self._next_ns:
            return False
        self._last_next_ns = self._next_ns
        self._next_ns = (t_ns // self._period_ns + 1) * self._period_ns
        return True

    def undo_due(self) -> None:
        """Forget the last :meth:`due` that returned True (its row was not taken)."""
        self._next_ns = self._last_next_ns

    def rewind(self) -> None:
        """The plant started again at t = 0 (a fresh plant): rows are due from t = 0 again."""
        self._next_ns = self._last_next_ns = 0

    def take(self, row: list[float]) -> None:
        """Keep and write one state row (the values of :meth:`sitl.plant.Plant.state_row`)."""
        if self.names is None:
            self.names = _columns_of_row(len(row))
            if self._fh is not None:
                self._fh.write(",".join(self.names) + "\n")
        if self._kept is not None:
            self._kept.append(row)
        if self._fh is not None:
            self._pending.append(row)
            if len(self._pending) >= self._chunk_rows:
                self._write_pending()

    def _write_pending(self) -> None:
        if self._fh is not None and self._pending:
            self._fh.write(_format_rows(self._pending))
        self._pending = []

    @property
    def columns(self) -> StateColumns:
        """The kept rows by column name (needs ``keep=True`` or ``path=None``)."""
        if self._kept is None:
            raise RuntimeError("this StateCsvWriter keeps no rows: create it with keep=True")
        return StateColumns(self._kept, self.names or [])

    def close(self) -> None:
        if self._fh is not None:
            self._write_pending()
            self._fh.close()
            self._fh = None
        self._open = False


class RunLogs:
    """``truth.jsonl`` and ``state.csv`` in one directory, attached to one plant."""

    def __init__(self, log_dir: Path, state_rate_hz: float = 100.0, *, keep_state: bool = False) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.truth = TruthLog(self.log_dir / TRUTH_FILE)
        self.state = StateCsvWriter(self.log_dir / STATE_FILE, state_rate_hz, keep=keep_state)

    def attach(self, plant: Plant) -> "RunLogs":
        """Listen to the plant's truth events and write its first state row; returns self."""
        plant.add_listener(self.truth)
        self.state.sample(plant)
        return self

    def sample(self, plant: Plant) -> None:
        self.state.sample(plant)

    def write(self, record: dict[str, Any]) -> None:
        """An extra truth record (e.g. the endpoint's counters when it stops)."""
        self.truth.write(record)

    def close(self) -> None:
        self.truth.close()
        self.state.close()


def read_truth(path: Path) -> list[dict[str, Any]]:
    """The records of a ``truth.jsonl`` file."""
    with Path(path).open(encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]
