"""The cluster stage on a lake: tags and `clusters` table, incremental runs, stable ids."""

from __future__ import annotations

import datetime as dt
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest

from curation.cluster import ClusterConfig, DistanceWeights, exact_labels, state_vectors
from curation.cluster.stage import fut_array, run_cluster
from curation.lake import Lake
from curation.states import run_states
from curation.synth import SynthConfig, synthesize


@pytest.fixture(scope="module")
def small_logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("clu") / "lake"
    synthesize(root, SynthConfig(vehicles=2, days=2, seed=5, rows_target=60_000))
    return root


def fresh(small_logs: Path, tmp_path: Path, days: list[str]) -> Path:
    lake = tmp_path / "lake"
    for d in days:
        shutil.copytree(small_logs / "drive_logs" / f"date={d}", lake / "drive_logs" / f"date={d}")
    return lake


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Two labelings define the same partition (label values may differ)."""
    pairs = np.unique(np.stack([a, b], axis=1), axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


def test_full_run_matches_exact_upgma_and_fills_tags(small_logs: Path, tmp_path: Path) -> None:
    lake = fresh(small_logs, tmp_path, ["2024-01-01", "2024-01-02"])
    run_states(lake)
    s = run_cluster(lake, config=ClusterConfig(exact_max_states=100_000))
    t = Lake(lake).read("trajectory_states")
    n = t.num_rows
    assert 1000 < n < 20_000 and s.mode == "full"
    z = state_vectors(fut_array(t.column("fut_xy"), n), t.column("v").to_numpy(), t.column("a").to_numpy(),
                      t.column("h").to_numpy(), DistanceWeights())
    ids = t.column("cluster_id").to_numpy()
    assert same_partition(ids, exact_labels(z, 10.0))
    assert t.column("cluster_exact").to_numpy().all()
    # denormalised tags agree with the ids
    _, inv, cnt = np.unique(ids, return_inverse=True, return_counts=True)
    assert np.array_equal(t.column("cluster_size").to_numpy(), cnt[inv])
    assert np.array_equal(t.column("is_singleton").to_numpy(), cnt[inv] == 1)
    assert set(t.column("tag_run_id").to_pylist()) == {s.run_id}
    c = Lake(lake).read("clusters")
    assert c.num_rows == len(cnt) == s.counts["clusters"]
    assert pc.sum(c.column("size")).as_py() == n
    assert c.column("active").to_numpy().all()
    # the representative is a member of its cluster
    rep = dict(zip(c.column("cluster_id").to_pylist(), c.column("representative_state_id").to_pylist(), strict=True))
    member = dict(zip(t.column("state_id").to_pylist(), ids.tolist(), strict=True))
    assert all(member[r] == cid for cid, r in rep.items())
    runs = Lake(lake).read("runs").sort_by("started_at").to_pylist()
    assert runs[-1]["command"] == "cluster" and json.loads(runs[-1]["counts"])["clusters"] == len(cnt)


def test_incremental_keeps_ids_and_first_seen(small_logs: Path, tmp_path: Path) -> None:
    lake = fresh(small_logs, tmp_path, ["2024-01-01"])
    run_states(lake)
    s1 = run_cluster(lake)
    before = Lake(lake).read("trajectory_states").select(["state_id", "cluster_id"])
    c1 = {r["cluster_id"]: r for r in Lake(lake).read("clusters").to_pylist()}
    shutil.copytree(small_logs / "drive_logs" / "date=2024-01-02", lake / "drive_logs" / "date=2024-01-02")
    run_states(lake)
    s2 = run_cluster(lake)
    assert s2.mode == "incremental" and s2.counts["new_states"] > 0
    after = Lake(lake).read("trajectory_states").select(["state_id", "cluster_id", "date"])
    old_ids = dict(zip(before.column("state_id").to_pylist(), before.column("cluster_id").to_pylist(), strict=True))
    new_ids = dict(zip(after.column("state_id").to_pylist(), after.column("cluster_id").to_pylist(), strict=True))
    kept = sum(old_ids[k] == new_ids[k] for k in old_ids)
    assert kept == s2.counts["ids_kept"] and kept >= 0.9 * len(old_ids)
    c2 = {r["cluster_id"]: r for r in Lake(lake).read("clusters").to_pylist()}
    for cid, row in c2.items():
        if cid in c1 and row["active"]:
            assert row["first_seen_run"] == s1.run_id
            assert row["last_seen_run"] == s2.run_id
    new_clusters = [r for cid, r in c2.items() if cid not in c1]
    assert new_clusters and all(r["first_seen_run"] == s2.run_id for r in new_clusters)
    assert all(cid >= max(c1) + 1 for cid in c2 if cid not in c1)  # fresh ids never reuse old ones
    # nothing new the third time
    s3 = run_cluster(lake)
    assert s3.mode == "nothing_new"


def test_day_by_day_equals_full(small_logs: Path, tmp_path: Path) -> None:
    """SPEC: clustering day by day gives the same clusters as --full on the same lake (exact mode)."""
    lake = fresh(small_logs, tmp_path, ["2024-01-01"])
    run_states(lake)
    run_cluster(lake)
    shutil.copytree(small_logs / "drive_logs" / "date=2024-01-02", lake / "drive_logs" / "date=2024-01-02")
    run_states(lake)
    s2 = run_cluster(lake)
    assert s2.mode == "incremental" and s2.counts["exact_states"] == s2.counts["states"]
    day = Lake(lake).read("trajectory_states", columns=["state_id", "cluster_id"]).sort_by("state_id")
    s3 = run_cluster(lake, full=True)
    assert s3.mode == "full"
    full = Lake(lake).read("trajectory_states", columns=["state_id", "cluster_id"]).sort_by("state_id")
    a, b = day.column("cluster_id").to_numpy(), full.column("cluster_id").to_numpy()
    assert same_partition(a, b)
    assert (a == b).all()  # --full keeps the ids of clusters that persist: here all of them


def test_rebuilt_date_forces_full_and_tau_change_forces_full(small_logs: Path, tmp_path: Path) -> None:
    lake = fresh(small_logs, tmp_path, ["2024-01-01", "2024-01-02"])
    run_states(lake)
    run_cluster(lake)
    run_states(lake, dates=[dt.date(2024, 1, 2)])
    s = run_cluster(lake)
    assert s.mode == "full" and "removed or rebuilt" in s.reason
    s = run_cluster(lake, tau=8.0)
    assert s.mode == "full" and "tau" in s.reason
    t = Lake(lake).read("trajectory_states")
    assert t.column("cluster_id").null_count == 0


def test_cluster_without_states_is_a_clear_error(tmp_path: Path) -> None:
    from curation.errors import LakeError

    with pytest.raises(LakeError, match="curation states"):
        run_cluster(tmp_path)
