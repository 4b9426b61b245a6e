"""Selection from cluster counts (``curation.select.counts``, ``algorithm.plan`` / ``resolve``) gives
the same picks as the scan of every state: against the array implementation that drew state by state
(kept below as the reference), and on lakes, the counts path against the scan path."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import curation.select.stage as select_stage
from curation.labels import add_labels
from curation.lake import Lake
from curation.select import run_select
from curation.select.algorithm import (FAMILIAR, NOVEL_CLUSTER, NOVEL_SINGLETON, RANDOM_FILL, SelectConfig,
                                       canonical_clusters, depth_cap, select)
from curation.splits import DEFAULT_TEST_SHARE


def reference_select(state_ids: Any, cluster_ids: Any, is_singleton: Any, labeled: Any, budget: int, alpha: float,
                     beta: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(positions, reasons): the selection drawn state by state over the whole canonical order, as
    ``select`` did before it was split into a plan from counts and its resolution."""
    cfg = SelectConfig(budget=budget, alpha=alpha, beta=beta, seed=seed)
    order, bounds, labeled_sorted = canonical_clusters(state_ids, cluster_ids, is_singleton, labeled)
    sizes = np.diff(bounds)
    k = sizes.size
    group = np.repeat(np.arange(k), sizes)
    avail = ~labeled_sorted  # unlabeled and not yet selected, in canonical order
    n_labeled = np.bincount(group, weights=~avail, minlength=k).astype(np.int64)
    caps = depth_cap(sizes, cfg.beta)
    rng = np.random.default_rng(cfg.seed)

    total = min(cfg.budget, int(avail.sum()))
    picks: list[np.ndarray] = []
    reasons: list[str] = []
    reason_len: list[int] = []

    def take(pos: np.ndarray, reason: str) -> int:
        avail[pos] = False
        picks.append(pos)
        reasons.append(reason)
        reason_len.append(pos.size)
        return int(pos.size)

    def fill(remaining: int) -> int:
        if remaining <= 0:
            return 0
        pool = np.flatnonzero(avail)
        r = min(remaining, pool.size)
        return take(pool[rng.choice(pool.size, size=r, replace=False)], RANDOM_FILL)

    # 1. novel phase
    novel_target = min(cfg.novel_target, total)
    remaining = novel_target
    if remaining > 0:
        cand = np.flatnonzero(n_labeled == 0)
        for g in cand[rng.permutation(cand.size)].tolist():
            if remaining == 0:
                break
            s, e = int(bounds[g]), int(bounds[g + 1])
            if e - s == 1:
                remaining -= take(np.array([s], np.int64), NOVEL_SINGLETON)
            else:
                m = min(int(caps[g]), remaining)
                remaining -= take(s + rng.choice(e - s, size=m, replace=False), NOVEL_CLUSTER)
        remaining -= fill(remaining)

    # 2.-3. familiar phase: every pick so far counts as labeled
    familiar_target = total - (novel_target - remaining)
    remaining = familiar_target
    if remaining > 0:
        n_avail = np.bincount(group, weights=avail, minlength=k).astype(np.int64)
        familiar = sizes - n_avail > 0  # has a labeled or an already selected member
        cand = np.flatnonzero(familiar & (n_avail > 0))
        for g in cand[rng.permutation(cand.size)].tolist():
            if remaining == 0:
                break
            s, e = int(bounds[g]), int(bounds[g + 1])
            members = s + np.flatnonzero(avail[s:e])
            m = min(int(caps[g]), members.size, remaining)
            remaining -= take(members[rng.choice(members.size, size=m, replace=False)], FAMILIAR)
        remaining -= fill(remaining)

    pos = np.concatenate(picks) if picks else np.zeros(0, np.int64)
    why = np.repeat(np.array(reasons, dtype=object), reason_len) if picks else np.zeros(0, dtype=object)
    assert pos.size == total, (pos.size, total)
    return order[pos], why



def _random_case(rng: np.random.Generator) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    k = int(rng.integers(1, 40))
    sizes = rng.choice([1, 1, 2, 3, 7, 20, 60], size=k)
    cid = np.repeat(rng.permutation(1000)[:k], sizes)
    n = cid.size
    sid = [f"log{int(v)}@{i:05d}" for i, v in enumerate(rng.integers(0, 50, n))]
    labeled = rng.random(n) < rng.choice([0.0, 0.05, 0.3, 0.9])
    _, inv, cnt = np.unique(cid, return_inverse=True, return_counts=True)
    return sid, cid, cnt[inv.ravel()] == 1, labeled


@pytest.mark.parametrize("case", range(60))
def test_plan_and_resolve_give_the_state_by_state_selection(case: int):
    rng = np.random.default_rng(1000 + case)
    sid, cid, single, labeled = _random_case(rng)
    budget = int(rng.choice([0, 1, 5, 30, 200, 10_000]))  # up to more than every unlabeled state: fills
    alpha, beta = float(rng.choice([0.0, 0.3, 0.5, 1.0])), float(rng.choice([0.05, 0.4, 1.0]))
    got = select(sid, cid, single, labeled, budget, alpha, beta, seed=case)
    pos, why = reference_select(sid, cid, single, labeled, budget, alpha, beta, seed=case)
    assert got.indices.tolist() == pos.tolist()
    assert got.reasons.tolist() == why.tolist()


def _manifest(s) -> pa.Table:
    return pq.read_table(Path(s.manifest_dir) / "manifest.parquet")


def _scan_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(select_stage, "counts_pool", lambda lake, share: None)


@pytest.mark.parametrize(("budget", "alpha", "beta", "seed"), [(300, 0.6, 0.4, 5), (40, 1.0, 0.05, 1),
                                                               (100_000, 0.5, 0.3, 2), (500, 0.0, 1.0, 3)])
def test_counts_path_equals_the_scan(tagged_lake: Path, monkeypatch: pytest.MonkeyPatch, budget, alpha, beta, seed):
    first = run_select(tagged_lake, 200, 0.5, 0.4, seed=9, run_id="first")
    add_labels(tagged_lake, first.manifest_dir)       # a labeled pool: familiar clusters
    fast = run_select(tagged_lake, budget, alpha, beta, seed=seed, run_id="fast")
    assert fast.counts["path"] == "counts"
    with monkeypatch.context() as m:
        _scan_only(m)
        slow = run_select(tagged_lake, budget, alpha, beta, seed=seed, run_id="slow")
    assert slow.counts["path"] == "scan"
    assert _manifest(fast).equals(_manifest(slow))
    drop = {"path"}
    assert {k: v for k, v in fast.counts.items() if k not in drop} == {k: v for k, v in slow.counts.items()
                                                                        if k not in drop}
    assert fast.candidates == slow.candidates
    if budget > fast.counts["unlabeled"]:
        assert fast.counts["random_fill"] > 0 or fast.counts["selected"] == fast.counts["unlabeled"]


@pytest.mark.parametrize("share", [0.0, DEFAULT_TEST_SHARE, 0.35])
def test_test_shares(tagged_lake: Path, monkeypatch: pytest.MonkeyPatch, share: float):
    fast = run_select(tagged_lake, 300, 0.5, 0.4, seed=4, run_id="fast", test_share=share)
    assert fast.counts["path"] == ("scan" if share == 0.35 else "counts")   # another share: no counts kept
    with monkeypatch.context() as m:
        _scan_only(m)
        slow = run_select(tagged_lake, 300, 0.5, 0.4, seed=4, run_id="slow", test_share=share)
    assert _manifest(fast).equals(_manifest(slow))
    assert fast.counts["excluded_test_states"] == slow.counts["excluded_test_states"]


def test_summary_without_test_counts_is_scanned_then_counted(tagged_lake: Path):
    """A summary written before it kept n_test (in the one-table layout, ``micro_clusters``): the
    selection scans; the next run counts the test split's states once and keeps them, in the
    summary's tables of now (the old table is dropped)."""
    import shutil

    from curation.cluster.snapshot import SNAPSHOT_DIR
    from curation.cluster.stage import _last_cluster_run, load_summary, run_cluster, test_states_per_micro
    from curation.cluster.store import NOVELTY, RETIRED, VERSIONS, read_micro_clusters, summary_table

    lake = Lake(tagged_lake)
    mc = read_micro_clusters(lake)
    want = mc.column("n_test").to_numpy()
    old = mc.drop_columns(["n_test"])
    from deltalake import write_deltalake
    write_deltalake(str(lake.table_path(RETIRED)), old, mode="overwrite")
    for name in (VERSIONS, NOVELTY):
        shutil.rmtree(lake.table_path(name))
    shutil.rmtree(tagged_lake / SNAPSHOT_DIR, ignore_errors=True)
    assert summary_table(lake) == RETIRED and "n_test" not in read_micro_clusters(lake).column_names
    assert run_select(tagged_lake, 100, 0.5, 0.4, run_id="before").counts["path"] == "scan"
    assert test_states_per_micro(lake, len(want)).tolist() == want.tolist()
    radius = float(_last_cluster_run(lake)["params"]["summary_radius"])  # type: ignore[index]
    assert load_summary(lake, radius).n_test.tolist() == want.tolist()   # what a night starts from
    from curation.tag import run_tag
    run_tag(tagged_lake)          # what `labels add` runs: it keeps the count from then on
    assert summary_table(lake) == VERSIONS and not lake.has_table(RETIRED)
    assert read_micro_clusters(lake).column("n_test").to_pylist() == want.tolist()
    run_cluster(tagged_lake, full=True)
    got = read_micro_clusters(lake).column("n_test").to_numpy()
    assert got.tolist() == want.tolist()
    assert run_select(tagged_lake, 100, 0.5, 0.4, run_id="after").counts["path"] == "counts"


def test_members_disagreeing_with_the_counts_fall_back_to_the_scan(tagged_lake: Path, caplog):
    """Counts that do not match the members (a hand-edited summary) are not trusted."""
    from curation.cluster.store import VERSIONS

    lake = Lake(tagged_lake)
    mc = lake.read(VERSIONS)
    n_test = mc.column("n_test").to_numpy().copy()
    n_test[:] = 0                                    # claims no state is in the test split
    lake.write(VERSIONS, mc.set_column(mc.schema.get_field_index("n_test"), "n_test", pa.array(n_test)),
               mode="overwrite")
    s = run_select(tagged_lake, 300, 0.5, 0.4, run_id="x")
    assert s.counts["path"] == "scan"
    assert "disagree with the clustering summary's counts" in caplog.text
    assert json.loads((Path(s.manifest_dir) / "summary.json").read_text())["counts"]["path"] == "scan"


def test_members_read_by_duckdb_equal_the_deltalake_read(tagged_lake: Path, monkeypatch: pytest.MonkeyPatch):
    """The drawn clusters' members from DuckDB's scans of the tables' files equal deltalake's read,
    and a lake whose files cannot be listed with their dates selects the same through deltalake."""
    import pyarrow.compute as pc

    from curation.select import counts

    lake = Lake(tagged_lake)
    pool = counts.counts_pool(lake, DEFAULT_TEST_SHARE)
    assert pool is not None
    micro = pool.micro.filter(pc.is_in(pool.micro.column("cluster_id"), value_set=pa.array(pool.cluster_id[::3])))
    got = counts._members_duckdb(lake, micro.column("micro_id"))
    assert got is not None
    ref = counts._members_arrow(lake, micro.column("micro_id"))

    def rows(t: pa.Table) -> pa.Table:
        return t.sort_by([(n, "ascending") for n in t.column_names])

    assert got[0].num_rows > 0
    for a, b in zip(got, ref, strict=True):
        assert a.schema == b.schema and rows(a).equals(rows(b))
    files = lake.partition_files("trajectory_states", "date")
    assert files is not None and files.num_rows == len(lake.delta("trajectory_states").file_uris())
    fast = run_select(tagged_lake, 300, 0.5, 0.4, seed=2, run_id="duckdb")
    monkeypatch.setattr(Lake, "partition_files", lambda self, name, column: None)
    slow = run_select(tagged_lake, 300, 0.5, 0.4, seed=2, run_id="deltalake")
    assert fast.counts["path"] == slow.counts["path"] == "counts"
    assert _manifest(fast).equals(_manifest(slow))
