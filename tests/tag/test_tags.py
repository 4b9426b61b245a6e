"""Novelty tags (SPEC §5): exact values on hand-made clusters, exact search, typicality."""

from __future__ import annotations

import numpy as np
import pytest

from curation.cluster.distance import norm_of_diff, pairwise
from curation.tag import compute_tags, nearest_centroid_distance, typicality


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


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nearest_centroid_distance_is_exact(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cen = rng.normal(0, 5, size=(300, 27)) * np.r_[np.ones(24), 0.1, 0.1, 0.1]
    q = rng.normal(0, 5, size=(2000, 27)) * np.r_[np.ones(24), 0.1, 0.1, 0.1]
    got = nearest_centroid_distance(q, cen, chunk=700)
    brute = pairwise(q, cen).min(axis=1)
    assert np.allclose(got, brute, rtol=0, atol=1e-9)


def test_typicality_exact_when_candidates_cover_everything() -> None:
    rng = np.random.default_rng(4)
    z = rng.normal(0, 3, size=(40, 27))
    got = typicality(z, k=5, candidates=100)
    d = pairwise(z, z)
    np.fill_diagonal(d, np.inf)
    expected = 1.0 / np.sort(d, axis=1)[:, :5].mean(axis=1)
    assert np.allclose(got, expected)
    assert np.all(norm_of_diff(z[:1] - z[1:2]) > 0)
