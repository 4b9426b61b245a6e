"""The constant-factor paths of a night: each gives what the plain computation gives."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from scipy.spatial import cKDTree

from curation.cluster.store import StoredRows
from curation.errors import LakeError
from curation.cluster.summary import Centroids, _d_rows, centroid_index, nearest_within
from curation.tagged import micro_ids

pytestmark = pytest.mark.unit


def _index_in(state_ids: pa.Array, a: pa.Table) -> np.ndarray:
    pos = pc.index_in(state_ids, value_set=a.column("state_id").combine_chunks())
    hit = np.asarray(pc.fill_null(pos, -1).to_numpy(zero_copy_only=False), np.int64)
    out = np.full(len(state_ids), -1, np.int64)
    out[hit >= 0] = a.column("micro_id").to_numpy()[hit[hit >= 0]]
    return out


def test_micro_ids_equal_arrow_index_in_with_missing_states() -> None:
    rng = np.random.default_rng(0)
    ids = np.array([f"s{i:05d}" for i in range(5000)], object)
    assigned = rng.permutation(5000)[:4000]
    a = pa.table({"state_id": pa.array(ids[assigned]), "micro_id": pa.array(rng.integers(0, 300, 4000))})
    states = pa.array(ids[rng.permutation(5000)])
    got = micro_ids(states, a)
    assert np.array_equal(got, _index_in(states, a))
    assert (got == -1).sum() == 1000


def test_micro_ids_take_the_first_row_of_a_state_assigned_twice() -> None:
    a = pa.table({"state_id": pa.array(["a", "b", "a"]), "micro_id": pa.array([7, 8, 9])})
    assert micro_ids(pa.array(["a", "c", "b"]), a).tolist() == [7, -1, 8]


def test_stored_rows_read_back_in_id_order_with_the_latest_version_of_each() -> None:
    """The summary's stored rows, in batches out of id order (as a Delta read gives them) and in
    versions (a later write replaces an earlier row; its new ids extend the summary), read back
    as one row per micro-cluster in id order; a write holding an id twice, or a missing id, is an error."""
    def part(batches: list[list[int]], tag: float) -> pa.Table:
        return pa.Table.from_batches([pa.record_batch({"micro_id": pa.array(b, pa.int64()),
                                                       "w": pa.array([tag + x for x in b])}) for b in batches])

    lake = SimpleNamespace(root="lake")
    base = part([[4, 5, 6], [0, 1, 2, 3], [7]], 0.0)
    rows = StoredRows(lake, [base, part([[8, 2], [5]], 100.0)])   # type: ignore[arg-type]
    assert rows.m == 9 and rows.stored == 11
    assert rows.current(["micro_id", "w"]).column("micro_id").to_pylist() == list(range(9))
    want = [0.0, 1.0, 102.0, 3.0, 4.0, 105.0, 6.0, 7.0, 108.0]
    assert rows.current(["w"]).column("w").to_pylist() == want
    assert rows.array("w", np.float64).tolist() == want
    with pytest.raises(LakeError, match="twice"):
        StoredRows(lake, [part([[0, 1], [1]], 0.0)])   # type: ignore[arg-type]
    with pytest.raises(LakeError, match="not 0..M-1"):
        StoredRows(lake, [part([[0, 2]], 0.0)])   # type: ignore[arg-type]


def test_nearest_within_and_d_rows_equal_the_stacked_computation() -> None:
    rng = np.random.default_rng(1)
    C = rng.normal(0, 2.0, (3000, 27))
    z = C[rng.integers(0, 3000, 2000)] + rng.normal(0, 0.05, (2000, 27))
    got = nearest_within(C, z, 1.0, chunk=700)
    # the plain computation: every centroid's d, the nearest within the radius among the 8 nearest in L2
    _, idx = cKDTree(C).query(z, k=8)
    from curation.cluster.kernels import pairs_nb
    want = np.full(len(z), -1)
    for i in range(len(z)):
        d = np.empty(8)
        both = np.vstack([z[i:i + 1], C[idx[i]]])
        pairs_nb(both, np.zeros(8, np.int64), np.arange(1, 9, dtype=np.int64), d)
        if d.min() <= 1.0:
            want[i] = idx[i][np.argmin(d)]
    assert np.array_equal(got, want)
    assert (got >= 0).mean() > 0.5
    a, b = rng.normal(size=(50, 27)), rng.normal(size=(50, 27))
    ref = np.empty(50)
    pairs_nb(np.vstack([a, b]), np.arange(50, dtype=np.int64), np.arange(50, 100, dtype=np.int64), ref)
    assert np.array_equal(_d_rows(a, b), ref)
    assert centroid_index(C).tree.n == 3000


def test_the_principal_axes_index_finds_the_plain_trees_neighbours() -> None:
    """Rotating the centroids keeps L2 distances: the same k nearest (trajectory-like rows, whose
    coordinates are correlated, are where the rotation speeds the tree up)."""
    rng = np.random.default_rng(2)
    steps = rng.normal(0, 1.0, (4000, 12, 2)).cumsum(axis=1)
    C = np.hstack([steps.reshape(4000, 24), rng.normal(0, 3.0, (4000, 3))])
    q = C[rng.integers(0, 4000, 500)] + rng.normal(0, 0.3, (500, 27))
    index = centroid_index(C)
    assert np.allclose(index.axes.T @ index.axes, np.eye(27))
    d_ref, i_ref = cKDTree(C).query(q, k=21)
    d, i = index.query(q, k=21)
    assert np.array_equal(i, i_ref)
    assert np.allclose(d, d_ref, rtol=1e-12)
    d_ref, i_ref = cKDTree(C).query(q, k=8, distance_upper_bound=4.0)
    _, i = index.query(q, k=8, distance_upper_bound=4.0 * (1 + 1e-9))
    assert np.array_equal(i, i_ref)
    w = rng.integers(1, 5, len(C)).astype(float)    # a summary's centroids: linear / weight, row by row
    _, i_w = centroid_index(Centroids(C * w[:, None], w)).query(q, k=21)
    assert np.array_equal(i_w, cKDTree(C).query(q, k=21)[1])
    one = centroid_index(C[:1])           # too few rows for axes: the identity
    assert np.array_equal(one.axes, np.eye(27)) and one.query(C[:1], k=1)[1].tolist() == [0]


def test_cluster_table_kernels_equal_the_array_computation() -> None:
    """The distance of each micro-cluster to its cluster's centroid, the nearest micro-cluster (first
    on ties) and the date range per cluster, as the (M, 27) array computation gives them."""
    from curation.cluster.kernels import d_to_group_nb, group_nearest_and_days_nb

    rng = np.random.default_rng(3)
    m, k = 5000, 40
    w = rng.integers(1, 6, m).astype(float)
    linear = rng.normal(0, 3.0, (m, 27)) * w[:, None]
    lab = rng.integers(0, k, m).astype(np.int64)
    lab[:2] = [0, 0]
    linear[1] = linear[0] / w[0] * w[1]           # a tie: the first row wins
    cen = rng.normal(0, 1.0, (k, 27))
    d = np.empty(m)
    d_to_group_nb(linear, w, lab, cen, d)
    C = linear / np.maximum(w, 1e-300)[:, None]
    assert np.array_equal(d, _d_rows(C, cen[lab]))
    first_day, last_day = rng.integers(0, 100, m), rng.integers(100, 200, m)
    best, lo, hi = np.full(k, -1), np.full(k, np.iinfo(np.int32).max), np.full(k, np.iinfo(np.int32).min)
    group_nearest_and_days_nb(lab, d, first_day, last_day, best, lo, hi)
    by = np.lexsort((np.arange(m), d, lab))
    assert np.array_equal(best, by[np.r_[0, np.flatnonzero(np.diff(lab[by])) + 1]])
    want_lo, want_hi = np.full(k, 10**9), np.full(k, -1)
    np.minimum.at(want_lo, lab, first_day)
    np.maximum.at(want_hi, lab, last_day)
    assert np.array_equal(lo, want_lo) and np.array_equal(hi, want_hi)


def test_inventory_from_the_delta_log_equals_the_scan(tagged_lake, tmp_path) -> None:
    """A night's plan reads each date's states runs and rows from the files' statistics: the same
    as the scan of the columns; a file that mixes runs (or has no statistics) makes it scan."""
    import datetime as dt

    from deltalake import DeltaTable, write_deltalake

    from curation.cluster.stage import _inventory_from_stats, _inventory_scan
    from curation.lake import Lake

    lake = Lake(tagged_lake)
    for name in ("trajectory_states", "assignments"):
        t = lake.delta(name)
        got = _inventory_from_stats(t)
        assert got is not None and got == _inventory_scan(t)
    day = dt.date(2024, 1, 1)
    mixed = pa.table({"date": [day, day, day], "states_run_id": ["r1", "r2", None], "x": [1, 2, 3]})
    write_deltalake(str(tmp_path / "mixed"), mixed, partition_by=["date"])
    t = DeltaTable(str(tmp_path / "mixed"))
    assert _inventory_from_stats(t) is None and _inventory_scan(t) == {day: (",r1,r2", 3)}
    nulls = pa.table({"date": [day, day], "states_run_id": pa.array([None, None], pa.string()), "x": [1, 2]})
    write_deltalake(str(tmp_path / "nulls"), nulls, partition_by=["date"])
    t = DeltaTable(str(tmp_path / "nulls"))
    assert _inventory_from_stats(t) == _inventory_scan(t) == {day: ("", 2)}


def test_absorb_into_reserved_rows_equals_absorb_into_new_arrays() -> None:
    """A summary loaded with room for the night's micro-clusters (load_summary(reserve=...)) is
    grown in place; the result equals the copying path, and a summary without room is left alone."""
    from curation.cluster.summary import Summary, _grown, absorb

    rng = np.random.default_rng(8)
    m, n = 3000, 2500
    z0 = rng.normal(0, 3.0, (m, 27))
    w = rng.integers(1, 5, m).astype(np.float64)
    sq = rng.uniform(0, 1, (m, 15)) * w[:, None]

    def summary(room: bool) -> Summary:
        lin, sqr = np.empty((m + n, 27)), np.empty((m + n, 15))
        lin[:m], sqr[:m] = z0 * w[:, None], sq
        return Summary(1.0, w.copy(), lin[:m], sqr[:m], np.full(m, 0.5), np.zeros(m, np.int32),
                       np.zeros(m, np.int32), np.array([f"r{i}" for i in range(m)], object), room=room)

    z = np.vstack([z0[rng.integers(0, m, n // 2)] + rng.normal(0, 0.05, (n // 2, 27)),
                   rng.normal(0, 6.0, (n - n // 2, 27))])
    day = np.full(n, 19000, np.int32)
    ids = np.array([f"s{i}" for i in range(n)], object)
    copied, mic_c, _ = absorb(summary(False), z, day, ids)
    grown_in, mic_g, _ = absorb(summary(True), z, day, ids)
    assert np.array_equal(mic_c, mic_g) and copied.m > m
    for f in ("weight", "linear", "square", "rmax", "first_day", "last_day", "representative"):
        assert np.array_equal(getattr(copied, f), getattr(grown_in, f)), f
    assert grown_in.linear.base is not None and grown_in.linear.base.shape[0] == m + n     # no copy was made
    base = np.zeros((10, 3))
    out = _grown(base[:4], np.ones((2, 3)), room=False)
    assert not base[4:].any() and out.shape == (6, 3)         # without room: a new array, the base untouched


def test_segments_to_compact_picks_the_most_superseded_and_bounds_the_total() -> None:
    from curation.cluster.store import segments_to_compact
    live = 10 * 100 + 40                         # 11 segments of 100, the last one 40
    stored = np.array([100] * 10 + [40])
    assert segments_to_compact(stored, live, 100, 0.5) == []                # nothing superseded
    stored[3] += 30
    stored[7] += 20
    assert segments_to_compact(stored, live, 100, 0.5) == [3]               # 30 >= 0.25 * 100
    stored[3] -= 10
    assert segments_to_compact(stored, live, 100, 0.5) == []                # 20 < 25: not worth a rewrite yet
    assert segments_to_compact(stored, live, 100, 0.0) == [3, 7]            # 0: every superseded segment
    over = np.array([100 + 60] * 10 + [40])                                 # 600 superseded > 0.5 * 1040
    got = segments_to_compact(over, live, 100, 0.5)
    assert len(got) == 2 and 600 - 60 * len(got) <= 0.5 * live < 600 - 60 * (len(got) - 1)


def test_a_compacting_summary_rewrites_about_a_segment_a_night_whatever_its_size() -> None:
    """Simulated nights of the 25-night benchmark's shape (a summary growing 2.6M -> 5M micro-clusters,
    each night changing 200k existing rows and adding 25k): per night, the compaction rewrites at
    most two segments' rows, and the superseded rows stay within ``compact_share``."""
    from curation.cluster.store import segments_to_compact
    rng = np.random.default_rng(3)
    seg, share, m = 262_144, 0.5, 2_600_000
    stored = np.bincount(np.arange(m) // seg).astype(np.int64)
    rewritten = []
    for _ in range(100):
        touched = rng.choice(m, 200_000, replace=False)      # a new version of each of these rows
        new = np.arange(m, m + 25_000)                         # and the new micro-clusters' rows
        m += len(new)
        k = -(-m // seg)
        stored = np.r_[stored, np.zeros(k - len(stored), np.int64)]
        stored += np.bincount(touched // seg, minlength=k) + np.bincount(new // seg, minlength=k)
        picked = segments_to_compact(stored, m, seg, share)
        live = np.clip(m - np.arange(k) * seg, 0, seg)
        stored[picked] = live[picked]
        rewritten.append(int(live[picked].sum()))
        assert stored.sum() - m <= share * m
    assert max(rewritten) <= 2 * seg and np.median(rewritten) <= seg
