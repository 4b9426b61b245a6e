"""The incremental linkage of an approximate summary: the previous clusters enter as blobs, the
night's new micro-clusters join them, form clusters of their own, or merge clusters; no cluster
is ever split."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from curation.cluster import StreamConfig, exact_labels
from curation.cluster.summary import Summary, absorb_within_budget, cluster_summary, cluster_summary_incremental

COARSE = StreamConfig(exact_max_states=0, exact_max_pairs=0)


def blobs(rng: np.random.Generator, centres: np.ndarray, n: int, sd: float) -> np.ndarray:
    k = rng.integers(0, len(centres), n)
    return centres[k] + rng.normal(0.0, sd, (n, centres.shape[1]))


def absorb(s: Summary, z: np.ndarray) -> Summary:
    ids = np.arange(s.states, s.states + len(z)).astype(str).astype(object)
    s, _, _, remap = absorb_within_budget(s, z, np.zeros(len(z), np.int32), ids, COARSE)
    assert remap is None or len(remap) == 0  # nothing earlier to remap
    return s


@pytest.fixture(scope="module")
def centres() -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.normal(0.0, 40.0, (6, 27))


def test_no_cluster_is_split_and_new_states_join_their_clusters(centres: np.ndarray) -> None:
    rng = np.random.default_rng(4)
    s = absorb(Summary.empty(0.0), blobs(rng, centres[:4], 3000, 0.25))
    night1, _ = cluster_summary(s, 10.0)
    m1 = s.m
    # night 2: more of the same blobs, and a new blob far from all of them
    s = absorb(s, np.vstack([blobs(rng, centres[:4], 1500, 0.25), blobs(rng, centres[5:], 400, 0.25)]))
    assert s.m > m1
    prev = np.full(s.m, -1, np.int64)
    prev[:m1] = night1
    lab, rep = cluster_summary_incremental(s, prev, 10.0)
    assert rep.linkage == "incremental" and rep.blobs == len(np.unique(night1))
    assert rep.macro_points == rep.blobs + (s.m - m1)
    for c in np.unique(night1):        # never split
        assert len(np.unique(lab[:m1][night1 == c])) == 1
    # the new micro-clusters near a blob joined its cluster; the far blob is a cluster of its own
    cen = s.centroids()
    home = np.argmin(((cen[:, None, :] - centres[None, :, :]) ** 2).sum(-1), axis=1)
    assert len(np.unique(lab[home == 5])) == 1 and not np.isin(lab[home == 5], lab[home != 5]).any()
    for c in range(4):
        assert len(np.unique(lab[home == c])) == 1
    assert len(np.unique(lab)) == 5


def test_a_night_that_bridges_two_clusters_merges_them() -> None:
    """Two groups 1.1 τ apart are separate clusters; a night filling the gap between them makes
    their average linkage fall under τ: the incremental linkage merges them, as the full one does."""
    rng = np.random.default_rng(5)
    a, b = np.zeros(27), np.zeros(27)
    b[0] = 11.0
    s = absorb(Summary.empty(0.0), np.vstack([a + rng.normal(0, 0.1, (300, 27)), b + rng.normal(0, 0.1, (300, 27))]))
    night1, _ = cluster_summary(s, 10.0)
    assert len(np.unique(night1)) == 2
    m1 = s.m
    t = rng.uniform(0.0, 1.0, 1500)
    s = absorb(s, a + t[:, None] * (b - a) + rng.normal(0, 0.1, (1500, 27)))
    prev = np.full(s.m, -1, np.int64)
    prev[:m1] = night1
    inc, _ = cluster_summary_incremental(s, prev, 10.0)
    full, _ = cluster_summary(s, 10.0)
    assert len(np.unique(full)) == 1 and len(np.unique(inc)) == 1


def test_night_by_night_stays_close_to_exact_and_to_at_once() -> None:
    """Five nights of states in 25 groups of different spreads: the nightly incremental linkage
    agrees with exact UPGMA of all states and with the summary linked at once (the benchmark
    bench_streaming_quality measures this on simulated driving)."""
    rng = np.random.default_rng(6)
    centres = rng.normal(0.0, 12.0, (25, 27))
    z = np.vstack([blobs(rng, centres, 800, sd) for sd in (0.2, 0.5, 1.0)])
    z = z[rng.permutation(len(z))]
    s, lab, micro = Summary.empty(0.0), np.zeros(0, np.int64), []
    for part in np.array_split(np.arange(len(z)), 5):
        m_before = s.m
        ids = part.astype(str).astype(object)
        s, mic, _, _ = absorb_within_budget(s, z[part], np.zeros(len(part), np.int32), ids, COARSE)
        micro.append(mic)
        if m_before:
            prev = np.full(s.m, -1, np.int64)
            prev[:m_before] = lab
            lab, _ = cluster_summary_incremental(s, prev, 10.0)
        else:
            lab, _ = cluster_summary(s, 10.0)
    nightly = lab[np.concatenate(micro)]
    once, _ = cluster_summary(s, 10.0)
    once = once[np.concatenate(micro)]
    ref = exact_labels(z, 10.0)
    assert adjusted_rand_score(ref, nightly) > 0.9
    assert adjusted_rand_score(once, nightly) > 0.9


def test_clusters_below_blob_min_states_are_relinked_micro_cluster_by_micro_cluster(centres: np.ndarray) -> None:
    """A cluster lighter than ``blob_min_states`` enters as its micro-clusters: with every cluster
    below it, the incremental linkage is the full linkage of the summary."""
    rng = np.random.default_rng(7)
    s = absorb(Summary.empty(0.0), blobs(rng, centres, 2000, 0.4))
    night1, _ = cluster_summary(s, 10.0)
    m1 = s.m
    s = absorb(s, blobs(rng, centres, 1000, 0.4))
    prev = np.full(s.m, -1, np.int64)
    prev[:m1] = night1
    free, rep = cluster_summary_incremental(s, prev, 10.0, blob_min_states=10**9)
    full, _ = cluster_summary(s, 10.0)
    assert rep.blobs == 0 and rep.macro_points == s.m
    assert np.array_equal(free, full)
    sizes = np.bincount(night1)
    _, rep10 = cluster_summary_incremental(s, prev, 10.0, blob_min_states=int(np.median(sizes)) + 1)
    assert 0 < rep10.blobs < len(sizes)
