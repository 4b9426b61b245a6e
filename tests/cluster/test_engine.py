import numpy as np
import pytest

from curation.cluster.distance import DistanceWeights, state_vectors
from curation.cluster.engine import ClusterConfig, cluster
from curation.cluster.exact import exact_labels
from curation.cluster.testing import generate_raw, generate_states
from cluster_helpers import canonical, same_partition

EXACT_SPARSE = dict(exact_max_states=10, snap_fraction=0.0, noise_sigma=0.0)


def _random_blobs(n, seed, scale):
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 6 * scale, size=(max(2, n // 40), 27))
    z = centres[rng.integers(0, len(centres), n)] + rng.normal(0, scale, size=(n, 27))
    return z


def _weighted(n, seed, w):
    raw = generate_raw(n, seed=seed)
    return state_vectors(raw["fut_xy"], raw["v"], raw["a"], raw["h"], w)


CASES = [
    ("generated", 1500, 0, 10.0, None),
    ("generated", 1500, 1, 5.0, None),
    ("generated", 1200, 2, 20.0, None),
    ("generated", 1500, 3, 10.0, DistanceWeights(k_a=1.0, k_v=1.0, k_h=5.0)),
    ("random", 1200, 4, 10.0, 0.15),
    ("random", 1200, 5, 3.0, 0.05),
]


def _make(kind, n, seed, par):
    if kind == "random":
        return _random_blobs(n, seed, par)
    return _weighted(n, seed, par)


@pytest.mark.parametrize("kind,n,seed,tau,par", CASES)
def test_sparse_path_equals_scipy(kind, n, seed, tau, par):
    z = _make(kind, n, seed, par)
    ref = exact_labels(z, tau)
    r = cluster(z, tau, ClusterConfig(**EXACT_SPARSE))
    assert r.report["sparse_components"] >= 1          # the scalable path ran
    assert same_partition(r.labels, ref)
    assert r.exact.all()
    assert r.labels.dtype == np.int64 and r.labels.min() == 0
    assert r.labels.max() == len(np.unique(r.labels)) - 1


@pytest.mark.parametrize("seed", [0, 1])
def test_giant_component_and_mixed_paths(seed):
    z = generate_states(2500, seed=seed)
    ref = exact_labels(z, 10.0)
    r = cluster(z, 10.0, ClusterConfig(exact_max_states=200, snap_fraction=0.0, noise_sigma=0.0))
    assert r.report["largest_component"] > 0.3 * len(z)  # chaining giant component
    assert r.report["exact_reference_components"] > 0 and r.report["sparse_components"] >= 1
    assert same_partition(r.labels, ref)


@pytest.mark.parametrize("seed,frac", [(0, 0.3), (1, 0.6)])
def test_duplicates_as_weights(seed, frac):
    z = generate_states(1500, seed=seed, dup_fraction=frac)
    ref = exact_labels(z, 10.0)
    r = cluster(z, 10.0, ClusterConfig(**EXACT_SPARSE))
    assert r.report["unique"] < len(z)
    assert same_partition(r.labels, ref)
    assert r.exact.all()


def test_stopped_vehicles_only():
    # near-identical states: one dense clique, every pair within tau
    rng = np.random.default_rng(3)
    z = np.zeros((400, 27)); z[:, :24] = rng.normal(0, 0.03, (400, 24))
    r = cluster(z, 10.0, ClusterConfig(**EXACT_SPARSE))
    assert same_partition(r.labels, exact_labels(z, 10.0))
    assert r.labels.max() == 0


@pytest.mark.parametrize("seed", [0, 1])
def test_exact_flag_is_truthful_scale_mode(seed):
    z = generate_states(2000, seed=seed)
    ref = canonical(exact_labels(z, 10.0))
    r = cluster(z, 10.0, ClusterConfig(exact_max_states=300, scale_above=0, exact_max_edges=0, levels_max_pairs=0, scale_snap_fraction=0.05))
    assert r.exact.any() and not r.exact.all()          # both kinds present
    lab = r.labels
    for c in np.unique(lab[r.exact]):
        mem = np.flatnonzero(lab == c)
        assert r.exact[mem].all()
        refc = np.unique(ref[mem])
        assert len(refc) == 1 and (ref == refc[0]).sum() == len(mem)


def test_default_config_exact_and_scale_mode_close():
    z = generate_states(3000, seed=7)
    from sklearn.metrics import adjusted_rand_score
    ref = exact_labels(z, 10.0)
    r = cluster(z, 10.0, ClusterConfig(exact_max_states=100))
    assert same_partition(r.labels, ref) and r.exact.all()          # default: exact
    r = cluster(z, 10.0, ClusterConfig(exact_max_states=100, scale_above=0, exact_max_edges=0, levels_max_pairs=0))
    assert adjusted_rand_score(ref, r.labels) > 0.95                # scale mode: close


def test_comparison_can_fail():
    z = generate_states(800, seed=0)
    ref = exact_labels(z, 10.0)
    bad = ref.copy()
    i = np.flatnonzero(np.bincount(ref)[ref] > 1)[0]
    bad[i] = ref.max() + 1                              # one state moved out of its cluster
    assert not same_partition(bad, ref)
    assert same_partition(ref + 5, ref)                 # label values do not matter


def test_progress_and_no_prints(capsys):
    calls = []
    z = generate_states(500, seed=0)
    r = cluster(z, 10.0, progress=lambda d, t, w: calls.append((d, t, w)))
    assert calls and calls[-1][0] == calls[-1][1]
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
    for key in ("n", "components", "largest_component", "states_exact", "shards", "seconds", "peak_rss_bytes"):
        assert key in r.report


def test_tiny_inputs():
    assert len(cluster(np.zeros((0, 27))).labels) == 0
    r = cluster(np.zeros((1, 27)))
    assert r.labels.tolist() == [0] and r.exact.all()
    r = cluster(np.zeros((3, 27)))
    assert r.labels.tolist() == [0, 0, 0]


def test_noise_groups_only_when_the_budget_needs_them():
    # a stopped blob (3 cm noise, radius about 0.45 in d) next to moving states
    rng = np.random.default_rng(5)
    blob = np.zeros((600, 27)); blob[:, :24] = rng.normal(0, 0.03, (600, 24))
    z = np.vstack([blob, generate_states(600, seed=5)])
    base = dict(exact_max_states=50, scale_above=0, exact_max_edges=0, levels_max_pairs=0, scale_snap_fraction=0.01, noise_sigma=0.03)
    # a budget the ladder meets without noise groups: they are not used
    loose = cluster(z, 10.0, ClusterConfig(**base, max_edges=1e9))
    assert loose.report["scale_mode"] and not loose.report["noise_groups"]
    assert loose.report["snap_radius"] == pytest.approx(0.1)
    # a radius cap below the blob's radius and a budget the split blob cannot meet: the
    # blob's pairs alone exceed it, so the noise groups are the fallback
    tight_cfg = ClusterConfig(**base, max_edges=5e3, max_snap_fraction=0.02)
    tight = cluster(z, 10.0, tight_cfg)
    assert tight.report["noise_groups"]
    assert tight.report["points"] < loose.report["points"]
    blob_points = np.unique(tight.labels[:600])
    assert len(blob_points) == 1                         # the blob is one cluster either way
    off = cluster(z, 10.0, ClusterConfig(**{**base, "noise_sigma": 0.0}, max_edges=5e3, max_snap_fraction=0.02))
    assert not off.report["noise_groups"] and off.report["points"] > tight.report["points"]
    # the previous behaviour on request; a wrong value is an error
    always = cluster(z, 10.0, ClusterConfig(**base, max_edges=1e9, noise_groups="always"))
    assert always.report["noise_groups"] and always.report["points"] < loose.report["points"]
    with pytest.raises(ValueError, match="noise_groups"):
        cluster(z, 10.0, ClusterConfig(**base, noise_groups="sometimes"))


def test_exact_above_scale_above_when_the_pairs_fit():
    z = generate_states(2500, seed=9)
    ref = exact_labels(z, 10.0)
    # above scale_above, but the exact tau-pairs fit the budget: the run stays exact
    r = cluster(z, 10.0, ClusterConfig(exact_max_states=100, scale_above=1000))
    assert not r.report["scale_mode"] and r.exact.all()
    assert 0 < r.report["exact_pairs_estimate"] <= ClusterConfig().exact_max_edges
    assert same_partition(r.labels, ref)
    # a budget below the estimate: exact by levels while the pairs fit levels_max_pairs
    est = r.report["exact_pairs_estimate"]
    v = cluster(z, 10.0, ClusterConfig(exact_max_states=100, scale_above=1000, exact_max_edges=est / 2,
                                       max_edges=est / 20))
    assert v.report["mode"] == "levels" and not v.report["scale_mode"] and v.exact.all()
    assert len(v.report["levels"]) >= 2 and v.report["edges"] < est / 5
    assert same_partition(v.labels, ref)
    # above both: scale mode (states snapped, not all exact)
    s = cluster(z, 10.0, ClusterConfig(exact_max_states=100, scale_above=1000, exact_max_edges=est / 2,
                                       levels_max_pairs=est / 2))
    assert s.report["scale_mode"] and s.report["mode"] == "scale" and not s.exact.all()
    # 0 keeps the old rule: scale mode above scale_above, no estimate
    o = cluster(z, 10.0, ClusterConfig(exact_max_states=100, scale_above=1000, exact_max_edges=0, levels_max_pairs=0))
    assert o.report["scale_mode"] and "exact_pairs_estimate" not in o.report


def test_exact_pairs_counted_on_a_subset(monkeypatch):
    import curation.cluster.engine as E

    z = generate_states(4000, seed=10)
    full = cluster(z, 10.0, ClusterConfig(exact_max_states=100, scale_above=1000)).report["exact_pairs_estimate"]
    monkeypatch.setattr(E, "_EXACT_COUNT_SUBSET", 1500)
    r = cluster(z, 10.0, ClusterConfig(exact_max_states=100, scale_above=1000))
    sub = r.report["exact_pairs_estimate"]
    assert sub != full and abs(sub / full - 1) < 0.3          # the subset, scaled to all pairs
    assert not r.report["scale_mode"] and r.exact.all()
