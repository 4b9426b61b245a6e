"""What the experiment's runner and its reports share: policy names, the strata of test states,
and the statistics over seeds (standard error, the paired difference with its 95 % interval)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

RANDOM, ACTIVE, SCHEDULE_SHARE, SCHEDULE_VAL = "random", "active", "schedule-share", "schedule-val"
SCHEDULES = (SCHEDULE_SHARE, SCHEDULE_VAL)

#: strata of test states by the number of training-split states in their cluster: (name, lo, hi), lo ≤ n < hi
STRATA: tuple[tuple[str, int, float], ...] = (
    ("unseen", 0, 1), ("rare", 1, 10), ("mid", 10, 100), ("common", 100, math.inf))
#: the per-stratum metric; each row also has ``{STRATUM_METRIC}_{name}`` per stratum and
#: ``{STRATUM_METRIC}_balanced``, the mean over the non-empty strata with equal weight
STRATUM_METRIC = "minADE_5"


def frequency_strata(test_cluster: np.ndarray, train_cluster: np.ndarray) -> np.ndarray:
    """(n_test,) int: the index in :data:`STRATA` of each test state, by how many training states
    share its cluster."""
    ids, counts = np.unique(np.asarray(train_cluster), return_counts=True)
    tc = np.asarray(test_cluster)
    n_train = np.zeros(tc.shape, np.int64)
    if len(ids):
        pos = np.minimum(np.searchsorted(ids, tc), len(ids) - 1)
        hit = ids[pos] == tc
        n_train[hit] = counts[pos[hit]]
    out = np.full(tc.shape, -1, np.int64)
    for i, (_, lo, hi) in enumerate(STRATA):
        out[(n_train >= lo) & (n_train < hi)] = i
    assert (out >= 0).all()
    return out


def stratum_scores(err: np.ndarray, strata: np.ndarray) -> dict[str, float]:
    """Per-stratum means of the per-state errors ``err`` (NaN for an empty stratum) and their
    equal-weight mean over the non-empty strata (``balanced``)."""
    out = {}
    for i, (name, _, _) in enumerate(STRATA):
        sel = strata == i
        out[f"{STRATUM_METRIC}_{name}"] = float(err[sel].mean()) if sel.any() else float("nan")
    vals = [v for v in out.values() if np.isfinite(v)]
    out[f"{STRATUM_METRIC}_balanced"] = float(np.mean(vals)) if vals else float("nan")
    return out


def se(values: Sequence[float]) -> float:
    """Standard error of the mean (0 for a single value)."""
    v = np.asarray(values, np.float64)
    return float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else 0.0


def ci95(values: Sequence[float]) -> tuple[float, float]:
    """The two-sided 95 % Student-t interval of the mean of ``values`` (paired per-seed
    differences): mean ± t(0.975, n − 1) · SE; (NaN, NaN) below two values."""
    v = np.asarray(values, np.float64)
    if v.size < 2:
        return float("nan"), float("nan")
    from scipy.stats import t

    half = float(t.ppf(0.975, v.size - 1)) * se(values)
    m = float(v.mean())
    return m - half, m + half


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    keys = list(rows[0]) if rows else []
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
