"""The incremental linkage of an approximate summary: the previous clusters enter as blobs, the
night's new micro-clusters join them, form clusters of their own, or merge clusters; a cluster
splits only when it is re-opened (tonight's states are a large share of it) or small."""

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


def _line(rng: np.random.Generator, at: float, n: int) -> np.ndarray:
    """n tight states whose first future point lies ``at`` metres along x (d between groups = the gap)."""
    z = rng.normal(0.0, 0.01, (n, 27))
    z[:, 0] += at
    return z


def _three_groups() -> tuple[Summary, np.ndarray, np.ndarray, np.ndarray]:
    """Night 1: A at 0 and B at 9 (one cluster: their average distance 9 < τ). Night 2: as many
    states again at A, and C at 17.5. Exact UPGMA of both nights merges B with C first (8.5), and
    then A stands apart ({B, C} is 14.7 from it on average): {A}, {B, C}.
    Returns (summary, night-1 labels padded with -1, tonight's states per micro-cluster, the
    group of each micro-cluster: 0 A, 1 B, 2 C)."""
    rng = np.random.default_rng(8)
    s = absorb(Summary.empty(0.0), np.vstack([_line(rng, 0.0, 300), _line(rng, 9.0, 300)]))
    night1, _ = cluster_summary(s, 10.0)
    assert len(np.unique(night1)) == 1
    m1, w1 = s.m, s.weight.copy()
    s = absorb(s, np.vstack([_line(rng, 0.0, 300), _line(rng, 17.5, 600)]))
    prev = np.full(s.m, -1, np.int64)
    prev[:m1] = night1
    fresh = s.weight.astype(np.float64)
    fresh[:m1] -= w1
    group = np.rint(s.centroids()[:, 0] / 9.0).astype(int)
    return s, prev, fresh, group


def test_a_cluster_a_night_grew_by_a_large_share_is_reopened_and_may_split() -> None:
    """{A, B} grew by half tonight: it is re-opened, its micro-clusters linked one by one with the
    night's, and the linkage gives what the full one does — A apart, B with C. Without re-opening
    (``reopen_share`` 0, or no count of tonight's states) the blob {A, B} cannot split."""
    s, prev, fresh, group = _three_groups()
    full, _ = cluster_summary(s, 10.0)
    assert full[group == 1][0] == full[group == 2][0] != full[group == 0][0]
    lab, rep = cluster_summary_incremental(s, prev, 10.0, reopen_share=0.25, fresh=fresh)
    assert rep.reopened == 1 and rep.blobs == 0
    assert adjusted_rand_score(full, lab) == 1.0
    for kept, rep0 in (cluster_summary_incremental(s, prev, 10.0, reopen_share=0.0, fresh=fresh),
                       cluster_summary_incremental(s, prev, 10.0)):
        assert rep0.reopened == 0 and rep0.blobs == 1
        assert kept[group == 0][0] == kept[group == 1][0] != kept[group == 2][0]


def test_a_cluster_grown_by_less_than_the_share_stays_one_blob() -> None:
    """Half of {A, B}'s states again tonight is under a share of 0.6: nothing is re-opened, and the
    linkage is the one without re-opening, bit for bit."""
    s, prev, fresh, _ = _three_groups()
    lab, rep = cluster_summary_incremental(s, prev, 10.0, reopen_share=0.6, fresh=fresh)
    kept, _ = cluster_summary_incremental(s, prev, 10.0, reopen_share=0.0)
    assert rep.reopened == 0 and rep.blobs == 1
    assert np.array_equal(lab, kept)


def test_reopening_stays_within_the_pair_budget() -> None:
    """Re-opening {A, B} would give the linkage the pairs A–B and B–C: under a budget of one pair,
    nothing is re-opened, and the linkage is the one without re-opening."""
    s, prev, fresh, _ = _three_groups()
    lab, rep = cluster_summary_incremental(s, prev, 10.0, max_pairs=1, reopen_share=0.25, fresh=fresh)
    kept, _ = cluster_summary_incremental(s, prev, 10.0, max_pairs=1, reopen_share=0.0)
    assert rep.reopened == 0 and rep.blobs == 1 and rep.macro_radius == 0.0
    assert np.array_equal(lab, kept)
