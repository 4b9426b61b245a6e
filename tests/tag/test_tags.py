"""Novelty tags (SPEC §5): exact values on hand-made clusters, exact search, typicality."""

from __future__ import annotations

import numpy as np
import pytest

from curation.cluster.distance import norm_of_diff, pairwise
from curation.tag import cluster_centroids, compute_tags, typicality


def point(x: float, v: float = 0.0) -> np.ndarray:
    z = np.zeros(27)
    z[0:24:2] = x  # every future point at (x, 0)
    z[25] = v / 40.0
    return z


def test_hand_made_clusters() -> None:
    z = np.stack([point(0), point(1), point(2),  # cluster 10 (A), one labeled member
                  point(50), point(52),  # cluster 11 (B): novel cluster
                  point(100),  # cluster 12 (C): novel singleton
                  point(-30)])  # cluster 13 (D): labeled singleton
    ids = np.array([10, 10, 10, 11, 11, 12, 13])
    labeled = np.array([False, True, False, False, False, False, True])
    t = compute_tags(z, ids, labeled)
    assert t.is_novel.tolist() == [False, False, False, True, True, True, False]
    assert (t.familiar_clusters, t.novel_clusters, t.novel_singletons) == (2, 1, 1)
    # familiar members: 0; others: d to the nearest familiar centroid (A at x=1: 12 points × |x-1|)
    assert t.novelty.tolist() == [0, 0, 0, 12 * 49, 12 * 51, 12 * 99, 0]


def test_cold_start_has_no_novelty_distance() -> None:
    z = np.stack([point(0), point(1), point(9)])
    t = compute_tags(z, np.array([1, 1, 2]), np.zeros(3, bool))
    assert t.is_novel.all() and np.isnan(t.novelty).all()


def test_typicality_exact_when_candidates_cover_everything() -> None:
    rng = np.random.default_rng(4)
    z = rng.normal(0, 3, size=(40, 27))
    got = typicality(z, k=5, candidates=100)
    d = pairwise(z, z)
    np.fill_diagonal(d, np.inf)
    expected = 1.0 / np.sort(d, axis=1)[:, :5].mean(axis=1)
    assert np.allclose(got, expected)
    assert np.all(norm_of_diff(z[:1] - z[1:2]) > 0)


def test_typicality_in_tree_order_equals_table_order() -> None:
    # the queries run in the tree's leaf order, in chunks; the result per state must be what a
    # query of every state in table order gives (PCA candidates, then the exact d)
    from scipy.spatial import cKDTree

    from curation.cluster.distance import pair_distances

    rng = np.random.default_rng(7)
    centres = rng.normal(0, 20, size=(30, 27))
    z = centres[rng.integers(0, 30, 3000)] + rng.normal(0, 0.5, size=(3000, 27))
    z[:200] = z[0]  # a stopped-vehicle blob of duplicates
    got = typicality(z, k=6, candidates=2, chunk=700)
    sample = z[np.random.default_rng(0).choice(len(z), size=len(z), replace=False)]
    mean = sample.mean(axis=0)
    _, _, vt = np.linalg.svd(sample - mean, full_matrices=False)
    proj = (z - mean) @ vt[:6].T
    _, idx = cKDTree(proj).query(proj, k=13)
    d = pair_distances(z, np.repeat(np.arange(len(z)), 13), idx.reshape(-1)).reshape(len(z), 13)
    d[idx == np.arange(len(z))[:, None]] = np.inf
    mean_d = np.sort(d, axis=1)[:, :6].mean(axis=1)
    want = np.where(mean_d > 0, 1.0 / np.maximum(mean_d, 1e-12), np.inf)
    assert np.array_equal(got, want)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_nearest_familiar_distance_is_exact(seed: int) -> None:
    # clusters of very different spreads (one wide, many tight, singletons), some familiar
    from curation.tag import cluster_centroids, nearest_familiar_distance

    rng = np.random.default_rng(seed)
    scale = np.r_[np.ones(24), 0.1, 0.1, 0.1]
    centres = rng.normal(0, 8, size=(120, 27)) * scale
    member = rng.integers(0, 120, 4000)
    spread = np.where(member == 0, 25.0, rng.uniform(0.05, 2.0, 120)[member])[:, None]
    z = centres[member] + rng.normal(0, 1, size=(4000, 27)) * spread * scale
    ids = np.where(np.arange(4000) < 150, 1000 + np.arange(4000), member)  # 150 singletons
    z[3000:3010] = z[2990]  # duplicates across clusters
    uniq, cen, inv = cluster_centroids(z, ids)
    familiar = rng.random(len(uniq)) < 0.3
    rows = np.flatnonzero(~familiar[inv])
    got = nearest_familiar_distance(z, inv, cen, familiar, rows)
    brute = pairwise(z[rows], cen[familiar]).min(axis=1)
    assert np.allclose(got, brute, rtol=0, atol=1e-9)
    # bit for bit the minimum of the distance kernel over every familiar centroid
    from curation.cluster.kernels import nearest_of_nb
    which, full = np.empty(len(rows), np.int64), np.empty(len(rows))
    nearest_of_nb(np.ascontiguousarray(z[rows]), np.ascontiguousarray(cen[familiar]), which, full)
    assert np.array_equal(got, full)
    assert np.isnan(nearest_familiar_distance(z, inv, cen, np.zeros(len(uniq), bool), rows)).all()


@pytest.mark.parametrize("seed", [0, 1])
def test_nearest_familiar_distance_by_buckets_equals_the_full_scan(seed: int) -> None:
    """The familiar centroids searched by buckets (a bound from each bucket's centre and radius)
    give the same distances, bit for bit, as scanning every familiar centroid for every group
    (one bucket holding them all)."""
    from curation.cluster.kernels import nearest_by_group_nb
    from curation.cluster.novelty import _buckets

    rng = np.random.default_rng(seed)
    scale = np.r_[np.ones(24), 0.1, 0.1, 0.1]
    centres = rng.normal(0, 8, size=(2500, 27)) * scale
    member = rng.integers(0, 2500, 20_000)
    z = centres[member] + rng.normal(0, 1, size=(20_000, 27)) * rng.uniform(0.05, 2.0, 2500)[member][:, None] * scale
    uniq, cen, inv = cluster_centroids(z, member)
    familiar = rng.random(len(uniq)) < 0.6
    rows = np.flatnonzero(~familiar[inv])
    order = rows[np.argsort(inv[rows], kind="stable")]
    groups, starts = np.unique(inv[order], return_index=True)
    starts = np.append(starts, order.size).astype(np.int64)
    f = np.ascontiguousarray(cen[familiar])
    fb, bcen, brad, bstart = _buckets(f)
    assert len(bcen) > 30 and bstart[-1] == len(f) and np.all(np.diff(bstart) >= 0)
    got, full = np.full(len(z), np.nan), np.full(len(z), np.nan)
    args = (order.astype(np.int64), starts, np.ascontiguousarray(cen[groups]))
    nearest_by_group_nb(z, np.zeros(0), *args, fb, bcen, brad, bstart, got)
    nearest_by_group_nb(z, np.zeros(0), *args, f, f[:1].copy(), np.array([np.inf]), np.array([0, len(f)], np.int64),
                        full)
    assert np.array_equal(got[rows], full[rows])
    # rows given as sums and weights: the centroids formed in the scan equal those divided beforehand
    w = rng.integers(1, 9, len(z)).astype(np.float64)
    sums, by_sums, divided = z * w[:, None], np.full(len(z), np.nan), np.full(len(z), np.nan)
    nearest_by_group_nb(sums, w, *args, fb, bcen, brad, bstart, by_sums)
    nearest_by_group_nb(sums / w[:, None], np.zeros(0), *args, fb, bcen, brad, bstart, divided)
    assert np.array_equal(by_sums[rows], divided[rows])
    assert np.allclose(got[rows], pairwise(z[rows], f).min(axis=1), rtol=0, atol=1e-9)
