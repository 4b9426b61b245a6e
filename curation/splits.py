"""Which logs are train, validation or test data (SPEC §9): one stable rule, no heavy imports.

A log's place depends on nothing but its ``log_id``: u = the first 8 bytes of sha256(log_id), read
big-endian as an unsigned integer, divided by 2⁶⁴. A log is a test log when u < ``test_share``
(default 0.2), a validation log (the experiment's) when ``test_share`` ≤ u < ``test_share`` +
``val_share``, else a training log. The split is the same on every run and machine, and a log never
moves between splits as the lake grows.

Selection must never pick test states (``test_split_mask``), otherwise the evaluation leaks. This
module is what the selection stage reads, so it needs only numpy and pyarrow: the nightly job runs
on a core install, without the training extra (PyTorch).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

DEFAULT_TEST_SHARE = 0.2
DEFAULT_VAL_SHARE = 0.1

__all__ = ["DEFAULT_TEST_SHARE", "DEFAULT_VAL_SHARE", "is_test_log", "log_hash_unit", "split_masks",
           "test_split_mask"]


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


def split_masks(log_ids: Sequence[str] | np.ndarray, test_share: float = DEFAULT_TEST_SHARE,
                val_share: float = DEFAULT_VAL_SHARE) -> tuple[np.ndarray, np.ndarray]:
    """(test, val): two disjoint (n,) bool masks by the hash unit u of each row's log:
    test ⇔ u < test_share (as :func:`test_split_mask`), val ⇔ test_share ≤ u < test_share + val_share."""
    if not 0.0 <= test_share < 1.0:
        raise ValueError(f"test_share must be in [0, 1), got {test_share!r}")
    if not 0.0 <= val_share < 1.0 - test_share:
        raise ValueError(f"val_share must be in [0, 1 − test_share), got {val_share!r}")
    ids = np.asarray(log_ids, dtype=object)
    uniq, inv = np.unique(ids, return_inverse=True)
    u = np.array([log_hash_unit(str(s)) for s in uniq], np.float64)[inv.reshape(-1)]
    test = u < test_share
    return test, ~test & (u < test_share + val_share)
