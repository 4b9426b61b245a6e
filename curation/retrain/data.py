"""Trajectory-states as arrays for training and evaluation, and the fixed test split (SPEC §9).

The test split is whole logs, chosen by a stable hash of ``log_id``: a log is a test log when the
first 8 bytes of sha256(log_id), read big-endian as an unsigned integer, divided by 2⁶⁴ fall below
``test_share`` (default 0.2). The split depends on nothing but the log id, so it is the same on every
run and machine, and a log never moves between train and test as the lake grows. Selection must
never pick test states (``test_split_mask``), otherwise the evaluation leaks.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.lake import Lake

DEFAULT_TEST_SHARE = 0.2
PAST_STEPS = 4
FUTURE_STEPS = 12

COLUMNS = ["state_id", "log_id", "past_xy", "v", "a", "h", "fut_xy", "cluster_id", "is_singleton"]


def log_hash_unit(log_id: str) -> float:
    """sha256(log_id) → first 8 bytes (big-endian) / 2⁶⁴, a stable number in [0, 1)."""
    return int.from_bytes(hashlib.sha256(log_id.encode("utf-8")).digest()[:8], "big") / 2.0**64


def is_test_log(log_id: str, test_share: float = DEFAULT_TEST_SHARE) -> bool:
    """Whether ``log_id`` belongs to the fixed test split."""
    if not 0.0 <= test_share < 1.0:
        raise ValueError(f"test_share must be in [0, 1), got {test_share!r}")
    return log_hash_unit(log_id) < test_share


def test_split_mask(log_ids: Iterable[str] | pa.Array | pa.ChunkedArray, test_share: float = DEFAULT_TEST_SHARE) -> np.ndarray:
    """(n,) bool: which rows (by their ``log_id``) are in the test split. Hashes each distinct log once."""
    if isinstance(log_ids, (pa.Array, pa.ChunkedArray)):
        arr = log_ids.combine_chunks() if isinstance(log_ids, pa.ChunkedArray) else log_ids
        uniq = pc.unique(arr)
        test = pa.array([is_test_log(s, test_share) for s in uniq.to_pylist()], pa.bool_())
        idx = pc.index_in(arr, value_set=uniq)
        return np.asarray(pc.take(test, idx).to_numpy(zero_copy_only=False), bool)
    ids = list(log_ids)
    memo: dict[str, bool] = {}
    return np.fromiter((memo.setdefault(s, is_test_log(s, test_share)) for s in ids), bool, len(ids))


test_split_mask.__test__ = False  # type: ignore[attr-defined]  # not a pytest test despite its name


@dataclass
class StateArrays:
    """Columns of n trajectory-states as numpy arrays (vehicle frame, metres, seconds).

    past: (n, 4, 2) at −2 … −0.5 s; fut: (n, 12, 2) at +0.5 … +6 s; v, a, h: (n,);
    state_id, log_id: (n,) object; cluster_id: (n,) int64 (−1 when untagged); is_singleton: (n,) bool.
    """

    state_id: np.ndarray
    log_id: np.ndarray
    past: np.ndarray
    v: np.ndarray
    a: np.ndarray
    h: np.ndarray
    fut: np.ndarray
    cluster_id: np.ndarray
    is_singleton: np.ndarray

    def __len__(self) -> int:
        return int(self.state_id.size)

    def take(self, idx: np.ndarray) -> StateArrays:
        return StateArrays(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def _xy(col: pa.ChunkedArray, n: int, steps: int) -> np.ndarray:
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if n == 0:
        return np.zeros((0, steps, 2))
    if arr.null_count:
        arr = pc.fill_null(arr, pa.scalar([[np.nan, np.nan]] * steps, arr.type))
    flat = np.asarray(arr.flatten().flatten().to_numpy(zero_copy_only=False), np.float64)
    if flat.size != n * steps * 2:
        raise ValueError(f"column has {flat.size} values, expected {n}×{steps}×2")
    return flat.reshape(n, steps, 2)


def _num(col: pa.ChunkedArray) -> np.ndarray:
    return np.nan_to_num(np.asarray(pc.fill_null(col, np.nan).to_numpy(), np.float64), nan=0.0, posinf=0.0, neginf=0.0)


def arrays_from_table(t: pa.Table) -> StateArrays:
    """Convert a table with the :data:`COLUMNS` (tag columns optional) to :class:`StateArrays`.

    Rows whose ``fut_xy`` or ``past_xy`` are missing or not finite are dropped."""
    n = t.num_rows
    fut = _xy(t.column("fut_xy"), n, FUTURE_STEPS)
    past = _xy(t.column("past_xy"), n, PAST_STEPS)
    cid = (np.asarray(pc.fill_null(t.column("cluster_id"), -1).to_numpy(), np.int64)
           if "cluster_id" in t.column_names else np.full(n, -1, np.int64))
    single = (np.asarray(pc.fill_null(t.column("is_singleton"), False).to_numpy(zero_copy_only=False), bool)
              if "is_singleton" in t.column_names else np.zeros(n, bool))
    out = StateArrays(
        np.asarray(t.column("state_id").to_pylist(), dtype=object),
        np.asarray(t.column("log_id").to_pylist(), dtype=object),
        past, _num(t.column("v")), _num(t.column("a")), _num(t.column("h")), fut, cid, single,
    )
    ok = np.isfinite(fut).all(axis=(1, 2)) & np.isfinite(past).all(axis=(1, 2))
    return out if ok.all() else out.take(np.flatnonzero(ok))


def load_states(lake: Lake) -> StateArrays:
    """Every trajectory-state of the lake, sorted by state_id (a deterministic order)."""
    from curation.tagged import tagged_states

    t = tagged_states(lake, columns=COLUMNS)
    t = t.take(pc.sort_indices(t, sort_keys=[("state_id", "ascending")]))
    return arrays_from_table(t)
