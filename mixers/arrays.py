"""The array type of the allocation code: float64 arrays, any shape.

Annotating with :data:`FloatArray` rather than a bare ``np.ndarray`` lets the type checker
follow the dtype through numpy's arithmetic (a bare ``np.ndarray`` turns every product
into ``Any``); shapes and units are in each function's docstring.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

__all__ = ["BoolArray", "FloatArray"]

#: float64 array of any shape (thrusts in N, commands in [0, 1], wrenches, matrices)
FloatArray: TypeAlias = npt.NDArray[np.float64]
#: boolean mask (which motors are healthy, free, at a bound)
BoolArray: TypeAlias = npt.NDArray[np.bool_]
