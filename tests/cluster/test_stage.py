"""The cluster stage on a lake: the summary, tags through tagged_states, nights, stable ids."""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from sklearn.metrics import adjusted_rand_score

from curation.cluster import DistanceWeights, StreamConfig, compute_tags, exact_labels, state_vectors
from curation.cluster.stage import fut_array, run_cluster
from curation.cluster.store import read_micro_clusters
from curation.cluster.summary import _d_rows
from curation.lake import Lake
from curation.states import run_states
from curation.synth import SynthConfig, synthesize
from curation.tagged import tagged_states

EXACT = StreamConfig(exact_max_states=100_000)
COARSE = StreamConfig(exact_max_states=500, exact_max_pairs=0)


@pytest.fixture(scope="module")
def small_logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("clu") / "lake"
    synthesize(root, SynthConfig(vehicles=2, days=2, seed=5, rows_target=60_000))
    return root


def fresh(small_logs: Path, tmp_path: Path, days: list[str]) -> Path:
    lake = tmp_path / "lake"
    for d in days:
        add_day(small_logs, lake, d)
    return lake


def add_day(small_logs: Path, lake: Path, d: str) -> None:
    shutil.copytree(small_logs / "drive_logs" / f"date={d}", lake / "drive_logs" / f"date={d}")


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Two labelings define the same partition (label values may differ)."""
    pairs = np.unique(np.stack([a, b], axis=1), axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


def vectors(t: pa.Table) -> np.ndarray:
    n = t.num_rows
    return state_vectors(fut_array(t.column("fut_xy"), n), t.column("v").to_numpy(), t.column("a").to_numpy(),
                         t.column("h").to_numpy(), DistanceWeights())


def tags(lake: Path) -> pa.Table:
    return tagged_states(Lake(lake)).sort_by("state_id")


def test_first_run_is_exact_upgma_and_fills_tags(small_logs: Path, tmp_path: Path) -> None:
    lake = fresh(small_logs, tmp_path, ["2024-01-01", "2024-01-02"])
    run_states(lake)
    s = run_cluster(lake, config=EXACT)
    t = tags(lake)
    n = t.num_rows
    assert 1000 < n < 20_000 and s.mode == "rebuild" and s.counts["exact"]
    ids = t.column("cluster_id").to_numpy()
    assert same_partition(ids, exact_labels(vectors(t), 10.0))
    assert t.column("cluster_exact").to_numpy().all()
    _, inv, cnt = np.unique(ids, return_inverse=True, return_counts=True)
    assert np.array_equal(t.column("cluster_size").to_numpy(), cnt[inv])
    assert np.array_equal(t.column("is_singleton").to_numpy(), cnt[inv] == 1)
    assert set(t.column("tag_run_id").to_pylist()) == {s.run_id}
    assert t.column("is_novel").to_numpy().all() and t.column("novelty").null_count == n  # nothing labeled
    c = Lake(lake).read("clusters")
    assert c.num_rows == len(cnt) == s.counts["clusters"]
    assert pc.sum(c.column("size")).as_py() == n and c.column("active").to_numpy().all()
    rep = dict(zip(c.column("cluster_id").to_pylist(), c.column("representative_state_id").to_pylist(), strict=True))
    member = dict(zip(t.column("state_id").to_pylist(), ids.tolist(), strict=True))
    assert all(member[r] == cid for cid, r in rep.items())
    # the exact summary: one micro-cluster per distinct state vector, weights sum to the states
    mc = read_micro_clusters(Lake(lake))
    assert pc.sum(mc.column("weight")).as_py() == n and mc.num_rows == s.counts["micro_clusters"] <= n
    runs = Lake(lake).read("runs").sort_by("started_at").to_pylist()
    assert runs[-1]["command"] == "cluster" and json.loads(runs[-1]["counts"])["clusters"] == len(cnt)


def test_a_night_appends_assignments_and_never_rewrites_states(small_logs: Path, tmp_path: Path) -> None:
    lake = fresh(small_logs, tmp_path, ["2024-01-01"])
    run_states(lake)
    s1 = run_cluster(lake, config=EXACT)
    a1 = Lake(lake).read("assignments").sort_by("state_id")
    c1 = {r["cluster_id"]: r for r in Lake(lake).read("clusters").to_pylist()}
    before = tags(lake).select(["state_id", "cluster_id"])
    add_day(small_logs, lake, "2024-01-02")
    run_states(lake)
    v_states = Lake(lake).delta("trajectory_states").version()
    s2 = run_cluster(lake, config=EXACT)
    assert s2.mode == "incremental" and s2.counts["new_states"] > 0 and s2.counts["exact"]
    assert Lake(lake).delta("trajectory_states").version() == v_states   # no state row rewritten
    a2 = Lake(lake).read("assignments")
    old = a2.filter(pc.equal(a2.column("run_id"), s1.run_id)).sort_by("state_id")
    assert old.equals(a1)                                                  # history untouched
    assert a2.num_rows == a1.num_rows + s2.counts["new_states"]
    after = tags(lake).select(["state_id", "cluster_id", "date"])
    assert after.column("cluster_id").null_count == 0
    old_ids = dict(zip(before.column("state_id").to_pylist(), before.column("cluster_id").to_pylist(), strict=True))
    new_ids = dict(zip(after.column("state_id").to_pylist(), after.column("cluster_id").to_pylist(), strict=True))
    kept = sum(old_ids[k] == new_ids[k] for k in old_ids)
    assert kept >= 0.9 * len(old_ids)
    c2 = {r["cluster_id"]: r for r in Lake(lake).read("clusters").to_pylist()}
    for cid, row in c2.items():
        if cid in c1 and row["active"]:
            assert row["first_seen_run"] == s1.run_id and row["last_seen_run"] == s2.run_id
            assert row["first_date"] == dt.date(2024, 1, 1)
    new_clusters = [r for cid, r in c2.items() if cid not in c1]
    assert new_clusters and all(r["first_seen_run"] == s2.run_id for r in new_clusters)
    assert all(cid >= max(c1) + 1 for cid in c2 if cid not in c1)         # fresh ids never reuse old ones
    assert all(not r["active"] for cid, r in c2.items() if cid in c1 and cid not in set(new_ids.values()))
    assert run_cluster(lake, config=EXACT).mode == "nothing_new"


def test_night_by_night_equals_rebuild_on_the_exact_summary(small_logs: Path, tmp_path: Path) -> None:
    lake = fresh(small_logs, tmp_path, ["2024-01-01"])
    run_states(lake)
    run_cluster(lake, config=EXACT)
    add_day(small_logs, lake, "2024-01-02")
    run_states(lake)
    assert run_cluster(lake, config=EXACT).mode == "incremental"
    night = tags(lake)
    s3 = run_cluster(lake, full=True, config=EXACT)
    assert s3.mode == "rebuild"
    full = tags(lake)
    a, b = night.column("cluster_id").to_numpy(), full.column("cluster_id").to_numpy()
    assert same_partition(a, b) and (a == b).all()      # a rebuild keeps the ids of clusters that persist
    assert same_partition(a, exact_labels(vectors(full), 10.0))


def test_rebuilt_date_and_tau_change_rebuild(small_logs: Path, tmp_path: Path) -> None:
    lake = fresh(small_logs, tmp_path, ["2024-01-01", "2024-01-02"])
    run_states(lake)
    run_cluster(lake, config=EXACT)
    run_states(lake, dates=[dt.date(2024, 1, 2)])
    s = run_cluster(lake, config=EXACT)
    assert s.mode == "rebuild" and "rebuilt or removed" in s.reason
    s = run_cluster(lake, tau=8.0, config=EXACT)
    assert s.mode == "rebuild" and "tau" in s.reason
    assert tags(lake).column("cluster_id").null_count == 0


def test_coarse_summary_bounds_and_agreement(small_logs: Path, tmp_path: Path) -> None:
    """Past the exact budget the summary holds micro-clusters of radius resolution·tau: every state
    lies within its micro-cluster's radius_max of the centroid, nothing is lost, and the partition
    stays close to exact UPGMA."""
    lake = fresh(small_logs, tmp_path, ["2024-01-01"])
    run_states(lake)
    run_cluster(lake, config=COARSE)
    add_day(small_logs, lake, "2024-01-02")
    run_states(lake)
    s = run_cluster(lake, config=COARSE)
    assert s.mode == "incremental" and not s.counts["exact"] and "radius 1" in s.counts["resolution"]
    t = tags(lake)
    n = t.num_rows
    assert t.column("cluster_id").null_count == 0 and not t.column("cluster_exact").to_numpy().any()
    mc = read_micro_clusters(Lake(lake)).sort_by("micro_id")
    w = mc.column("weight").to_numpy()
    assert w.sum() == n and mc.num_rows < n / 2
    lin = np.asarray(mc.column("linear").combine_chunks().flatten()).reshape(-1, 27)
    z = vectors(t)
    mid = t.column("micro_id").to_numpy()
    d = _d_rows(z, lin[mid] / w[mid, None])
    assert (d <= mc.column("radius_max").to_numpy()[mid] + 1e-6).all()
    assert np.allclose(np.bincount(mid, minlength=len(w)), w)
    ari = adjusted_rand_score(exact_labels(z, 10.0), t.column("cluster_id").to_numpy())
    assert ari > 0.9, ari


def test_coarsening_mid_stream_remaps_history(small_logs: Path, tmp_path: Path) -> None:
    lake = fresh(small_logs, tmp_path, ["2024-01-01"])
    run_states(lake)
    n1 = run_cluster(lake, config=StreamConfig(exact_max_states=6000, exact_max_pairs=0)).counts["states"]
    assert n1 < 6000
    add_day(small_logs, lake, "2024-01-02")
    run_states(lake)
    s = run_cluster(lake, config=StreamConfig(exact_max_states=6000, exact_max_pairs=0))
    assert s.mode == "incremental" and not s.counts["exact"] and s.counts["states"] > 6000
    a = Lake(lake).read("assignments")
    assert a.num_rows == s.counts["states"]
    assert pc.max(a.column("micro_id")).as_py() < s.counts["micro_clusters"]
    assert tags(lake).column("cluster_id").null_count == 0
    # the next run continues from the coarse summary without a rebuild
    assert run_cluster(lake, config=StreamConfig(exact_max_states=6000, exact_max_pairs=0)).mode == "nothing_new"


def test_labels_make_clusters_familiar_exactly_as_the_reference(small_logs: Path, tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    from curation.labels import import_labels
    from curation.tag import run_tag

    lake = fresh(small_logs, tmp_path, ["2024-01-01"])
    run_states(lake)
    run_cluster(lake, config=EXACT)
    t = tags(lake)
    pick = t.column("state_id").to_pylist()[::97]
    pq.write_table(pa.table({"state_id": pick}), tmp_path / "ids.parquet")
    import_labels(lake, tmp_path / "ids.parquet")
    r = run_tag(lake)
    assert r.counts["rewritten"] and r.counts["labeled_states"] == len(pick)
    t = tags(lake)
    labeled = np.isin(np.asarray(t.column("state_id").to_pylist()), pick)
    ref = compute_tags(vectors(t), t.column("cluster_id").to_numpy(), labeled)
    assert np.array_equal(t.column("is_novel").to_numpy(), ref.is_novel)
    assert np.allclose(np.asarray(t.column("novelty").to_numpy(zero_copy_only=False), float), ref.novelty, atol=1e-9)
    assert run_tag(lake).counts["rewritten"] is False          # nothing changed: nothing written
    # the next night counts the labels of old and new states alike
    add_day(small_logs, lake, "2024-01-02")
    run_states(lake)
    more = [s for s in tags(lake).column("state_id").to_pylist() if s.startswith("veh0001")][::50]
    pq.write_table(pa.table({"state_id": more}), tmp_path / "more.parquet")
    import_labels(lake, tmp_path / "more.parquet")
    assert run_cluster(lake, config=EXACT).mode == "incremental"
    t = tags(lake)
    labeled = np.isin(np.asarray(t.column("state_id").to_pylist()), pick + more)
    ref = compute_tags(vectors(t), t.column("cluster_id").to_numpy(), labeled)
    assert np.array_equal(t.column("is_novel").to_numpy(), ref.is_novel)
    assert np.allclose(np.asarray(t.column("novelty").to_numpy(zero_copy_only=False), float), ref.novelty, atol=1e-9)
    c = Lake(lake).read("clusters")
    assert pc.sum(c.column("n_labeled")).as_py() == labeled.sum()


def test_interrupted_run_is_rebuilt(small_logs: Path, tmp_path: Path) -> None:
    lake = fresh(small_logs, tmp_path, ["2024-01-01"])
    run_states(lake)
    run_cluster(lake, config=EXACT)
    add_day(small_logs, lake, "2024-01-02")
    run_states(lake)
    env = dict(os.environ, CURATION_FAILPOINT="cluster.summary_committed")
    r = subprocess.run([sys.executable, "-m", "curation.cli", "cluster", "--lake", str(lake), "-q"], env=env,
                       capture_output=True, text=True)
    assert r.returncode == -9, r.stderr
    s = run_cluster(lake, config=EXACT)
    assert s.mode == "rebuild", s.reason
    t = tags(lake)
    assert t.column("cluster_id").null_count == 0
    assert same_partition(t.column("cluster_id").to_numpy(), exact_labels(vectors(t), 10.0))


def test_cluster_without_states_is_a_clear_error(tmp_path: Path) -> None:
    from curation.errors import LakeError

    with pytest.raises(LakeError, match="curation states"):
        run_cluster(tmp_path)


def test_tagged_states_view_equals_the_python_reader(small_logs: Path, tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    from curation.labels import import_labels
    from curation.shell import connect_lake
    from curation.tag import run_tag

    lake = fresh(small_logs, tmp_path, ["2024-01-01"])
    run_states(lake)
    run_cluster(lake, config=COARSE)
    pick = tags(lake).column("state_id").to_pylist()[::53]
    pq.write_table(pa.table({"state_id": pick}), tmp_path / "ids.parquet")
    import_labels(lake, tmp_path / "ids.parquet")
    run_tag(lake)
    cols = ["state_id", "cluster_id", "cluster_size", "is_singleton", "is_novel", "novelty", "typicality", "micro_id",
            "cluster_exact", "tag_run_id"]
    want = tagged_states(Lake(lake), columns=cols).sort_by("state_id")
    con, _ = connect_lake(lake)
    got = con.sql(f"SELECT {', '.join(cols)} FROM tagged_states ORDER BY state_id").to_arrow_table()
    assert got.num_rows == want.num_rows
    for c in cols:
        assert got.column(c).to_pylist() == want.column(c).to_pylist(), c
