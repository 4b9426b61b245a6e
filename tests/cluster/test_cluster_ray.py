"""Clustering as Ray tasks gives the same clusters as the local backend (local Ray runtime)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from curation.cluster.store import read_micro_clusters
from curation.cluster.engine import ClusterConfig, cluster
from curation.cluster.testing import generate_states
from curation.cluster import StreamConfig
from curation.cluster.stage import run_cluster
from curation.lake import Lake
from curation.states import run_states
from curation.tagged import tagged_states

pytest.importorskip("ray")


@pytest.mark.parametrize("config", [
    # small components through the exact reference, the giant one through sparse UPGMA
    ClusterConfig(exact_max_states=300),
    # several large components, each its own sparse task
    ClusterConfig(exact_max_states=40),
    # scale mode: micro-clusters and noise groups before the shards
    ClusterConfig(exact_max_states=300, scale_above=0, exact_max_edges=0, levels_max_pairs=0, scale_snap_fraction=0.1),
], ids=["mixed", "many-sparse", "scale"])
def test_engine_ray_equals_local(config: ClusterConfig, ray_runtime: None) -> None:
    z = generate_states(2500, seed=3)
    a = cluster(z, 10.0, config)
    b = cluster(z, 10.0, config, backend="ray")
    assert a.report["sparse_components"] >= 1 and a.report["exact_reference_components"] >= 1
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.exact, b.exact)
    np.testing.assert_array_equal(a.component, b.component)
    assert a.report["edges"] == b.report["edges"]
    assert a.report["sparse_merges"] == b.report["sparse_merges"]


@pytest.mark.parametrize("config", [StreamConfig(exact_max_states=100_000), StreamConfig(exact_max_states=500, exact_max_pairs=0)],
                         ids=["exact", "coarse"])
def test_cluster_stage_ray_equals_local(config: StreamConfig, sim_lake: Path, tmp_path: Path, ray_runtime: None,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """Two nights (a rebuild, then an incremental night) with the nearest-micro-cluster search and
    the linkage as Ray tasks: the same tables as the local backend."""
    from curation.cluster import summary

    monkeypatch.setattr(summary, "RAY_MIN_STATES", 1)       # the small nights use Ray too
    days = sorted(p.name for p in (sim_lake / "drive_logs").iterdir())
    lakes = {}
    for backend in ("local", "ray"):
        root = tmp_path / backend
        shutil.copytree(sim_lake / "drive_logs" / days[0], root / "drive_logs" / days[0])
        run_states(root)
        run_cluster(root, backend=backend, config=config)
        shutil.copytree(sim_lake / "drive_logs" / days[1], root / "drive_logs" / days[1])
        run_states(root)
        s = run_cluster(root, backend=backend, config=config)
        assert s.mode == "incremental"
        lakes[backend] = Lake(root)
    cols = ["state_id", "cluster_id", "cluster_size", "cluster_exact", "micro_id", "is_novel", "novelty", "typicality"]
    ta, tb = (tagged_states(lk, columns=cols).sort_by("state_id") for lk in lakes.values())
    assert ta.num_rows > 1000
    assert ta.equals(tb)
    drop = ["first_seen_run", "first_seen_at", "last_seen_run", "last_seen_at", "created_run", "updated_run"]
    for name, key in (("clusters", "cluster_id"), ("micro_clusters", "micro_id")):
        ca, cb = ((read_micro_clusters(lk) if name == "micro_clusters" else lk.read(name)).sort_by(key)
                  for lk in lakes.values())
        assert ca.drop_columns([c for c in drop if c in ca.column_names]).equals(
            cb.drop_columns([c for c in drop if c in cb.column_names]))


def test_ray_tasks_get_writable_arrays(ray_runtime: None) -> None:
    """Ray hands tasks read-only views of its object store; numba would compile every kernel again
    for read-only arguments in every worker, so the tasks get writable copies."""
    from types import SimpleNamespace

    from curation.backends import map_pieces

    def flags(piece, holder):      # defined here: Ray ships it by value
        return piece[0].flags.writeable, holder.a.flags.writeable, float(piece[0].sum() + holder.a.sum())

    big = np.arange(200_000, dtype=np.float64)            # large enough for Ray's object store
    out = map_pieces(flags, [(big, 1), (big[:10], 2)], {"holder": SimpleNamespace(a=big)}, "ray")
    assert out == [(True, True, 2 * big.sum()), (True, True, big[:10].sum() + big.sum())]


def test_writable_copies_only_what_is_read_only() -> None:
    from types import SimpleNamespace

    from curation.backends import writable

    ro = np.arange(5.0)
    ro.setflags(write=False)
    rw = np.arange(3)
    assert writable(rw) is rw
    assert writable(ro).flags.writeable and writable(ro) is not ro
    t = writable((ro, rw, "x"))
    assert t[0].flags.writeable and t[1] is rw and t[2] == "x"
    h = SimpleNamespace(a=ro, name="h")
    h2 = writable(h)
    assert h2 is not h and h2.a.flags.writeable and h2.name == "h" and not h.a.flags.writeable
    plain = SimpleNamespace(a=rw)
    assert writable(plain) is plain
    assert writable({"k": ro})["k"].flags.writeable
