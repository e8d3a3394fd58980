"""state.csv text and kept columns: the compiled formatter against Python's own formatting."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.truth import _column_as_written, _format_rows, _row_format, state_columns

STATE_COLUMNS = state_columns(8)
C = len(STATE_COLUMNS)
_ROW_FORMAT = _row_format(C)
SPECIAL = [0.0, -0.0, 1e8, 1e9, 999999999.5, 99999999.95, 123456789.5, 1e-4, 1e-5, 9.9999999995e-5,
           np.inf, -np.inf, np.nan, 5e-324, 2.2e-308, 1e300, -1e-15, 0.5, 1.0, 123.0, 0.00012345, 1e29, 1e30]


def _rows(seed: int, n: int) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    rows = rng.standard_normal((n, C)) * 10.0 ** rng.uniform(-320, 35, (n, C))
    plain = rng.standard_normal((n, C)) * 10.0 ** rng.uniform(-6, 4, (n, C))
    decimal = np.round(rng.uniform(-1e9, 1e9, (n, C))) / 10.0 ** rng.integers(0, 12, (n, C))
    tie = (np.round(rng.uniform(1e8, 1e9, (n, C))) + 0.5) * 10.0 ** rng.integers(-12, 12, (n, C)).astype(float)
    pick = rng.integers(0, 5, (n, C))
    rows = np.where(pick == 1, plain, np.where(pick == 2, decimal, np.where(pick == 3, tie, rows)))
    rows[pick == 4] = rng.choice(SPECIAL, int((pick == 4).sum()))
    rows[:, 0] = np.round(rng.uniform(0, 6e11, n)) * 1e-9      # times, as the plant's nanoseconds give them
    rows[::5, 0] = np.round(rng.uniform(0, 1e6, len(rows[::5]))) * 5e-5   # on and near the 4th decimal's ties
    rows[::7, 0] = rng.choice(SPECIAL, len(rows[::7]))
    rows[1::9] = plain[1::9]                                    # whole rows the kernel writes
    return rows.tolist()


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_state_rows_are_written_as_python_formats_them(seed):
    rows = _rows(seed, 2000)
    assert _format_rows(rows) == "".join(_ROW_FORMAT % tuple(r) for r in rows)
    assert _format_rows(rows[1::9]) == "".join(_ROW_FORMAT % tuple(r) for r in rows[1::9])


@pytest.mark.parametrize("seed", [4, 5])
def test_kept_columns_are_the_written_text_parsed_back_bit_for_bit(seed):
    rows = _rows(seed, 2000)
    for i in range(C):
        fmt = "%.4f" if i == 0 else "%.9g"
        want = np.array([float(fmt % r[i]) for r in rows])
        assert _column_as_written(rows, i).tobytes() == want.tobytes(), STATE_COLUMNS[i]
