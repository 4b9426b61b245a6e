"""Array type aliases of the clustering code (annotations only: nothing here converts arrays)."""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Int32Array = NDArray[np.int32]
BoolArray = NDArray[np.bool_]
#: an array whose dtype the caller chooses (the kernels index and sum it; numba types it per call)
AnyArray = NDArray[Any]
#: (i, j, d) pair lists: the pairs' first and second point and their distance
Pairs = tuple[IntArray, IntArray, FloatArray]
