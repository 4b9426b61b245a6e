"""``run_select`` on a lake: manifest folder, segments, `selections` / `runs` rows, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from curation.labels import add_labels
from curation.lake import Lake
from curation.select import NotClusteredError, run_select, segments_table
from curation.select.testing import tagged_state, write_tagged_states

MANIFEST_COLUMNS = ["rank", "state_id", "log_id", "vehicle_id", "date", "timestamp_us", "reason", "cluster_id",
                    "novelty", "window_start_us", "window_end_us", "alpha", "beta", "budget", "seed"]


def test_manifest_folder_and_tables(tagged_lake: Path):
    s = run_select(tagged_lake, 300, 0.6, 0.4, seed=5, run_id="sel-1")
    mdir = Path(s.manifest_dir)
    assert mdir == Lake(tagged_lake).manifests_dir / "sel-1"
    assert sorted(p.name for p in mdir.iterdir()) == ["manifest.jsonl", "manifest.parquet", "retrain_job.json",
                                                      "segments.jsonl", "segments.parquet", "summary.json"]
    assert [p.name for p in mdir.parent.iterdir()] == ["sel-1"]  # no temporary folder left behind
    m = pq.read_table(mdir / "manifest.parquet")
    assert m.column_names == MANIFEST_COLUMNS
    assert m.num_rows == 300 == s.selected
    assert m.column("rank").to_pylist() == list(range(300))
    t = np.asarray(m.column("timestamp_us"))
    assert (np.asarray(m.column("window_start_us")) == t - 2_000_000).all()
    assert (np.asarray(m.column("window_end_us")) == t + 6_000_000).all()
    assert set(m.column("alpha").to_pylist()) == {0.6} and set(m.column("seed").to_pylist()) == {5}
    lines = [json.loads(x) for x in (mdir / "manifest.jsonl").read_text().splitlines()]
    assert [r["state_id"] for r in lines] == m.column("state_id").to_pylist()
    assert lines[0]["date"] == m.column("date")[0].as_py().isoformat()

    summary = json.loads((mdir / "summary.json").read_text())
    assert summary["run_id"] == "sel-1" and summary["budget"] == 300 and summary["alpha"] == 0.6
    assert summary["counts"]["selected"] == 300
    assert sum(summary["counts"][r] for r in ("novel_cluster", "novel_singleton", "familiar", "random_fill")) == 300
    assert summary["counts"]["novel_cluster"] + summary["counts"]["novel_singleton"] == 180  # ⌈.6·300⌉
    assert summary["trajectory_states_version"] == Lake(tagged_lake).version("trajectory_states")
    seg = pq.read_table(mdir / "segments.parquet")
    assert summary["segments"] == seg.num_rows and int(pc.sum(seg.column("states")).as_py()) == 300
    assert summary["segment_seconds"] == pytest.approx(pc.sum(seg.column("seconds")).as_py())
    job = json.loads((mdir / "retrain_job.json").read_text())
    assert job["manifest"] == str(mdir / "manifest.parquet") and "--manifest" in job["command"]

    lake = Lake(tagged_lake)
    sel = lake.read("selections")
    assert sel.num_rows == 300 and set(sel.column("run_id").to_pylist()) == {"sel-1"}
    assert sel.sort_by("rank").column("state_id").to_pylist() == m.column("state_id").to_pylist()
    runs = [r for r in lake.read("runs").to_pylist() if r["command"] == "select"]
    assert len(runs) == 1 and runs[0]["run_id"] == "sel-1" and runs[0]["status"] == "success"
    assert json.loads(runs[0]["counts"])["selected"] == 300


def test_same_seed_same_manifest_other_seed_differs(tagged_lake: Path):
    a = pq.read_table(Path(run_select(tagged_lake, 200, 0.5, 0.3, seed=1, run_id="a").manifest_dir) / "manifest.parquet")
    b = pq.read_table(Path(run_select(tagged_lake, 200, 0.5, 0.3, seed=1, run_id="b").manifest_dir) / "manifest.parquet")
    c = pq.read_table(Path(run_select(tagged_lake, 200, 0.5, 0.3, seed=2, run_id="c").manifest_dir) / "manifest.parquet")
    assert a.equals(b)
    assert a.column("state_id").to_pylist() != c.column("state_id").to_pylist()


def test_reused_run_id_is_refused(tagged_lake: Path):
    run_select(tagged_lake, 5, 0.5, 0.5, run_id="same")
    with pytest.raises(Exception, match="already exists"):
        run_select(tagged_lake, 5, 0.5, 0.5, run_id="same")


def test_budget_zero_writes_an_empty_manifest(tagged_lake: Path):
    s = run_select(tagged_lake, 0, 0.5, 0.5, run_id="empty")
    assert s.selected == 0 and s.segments == 0
    assert pq.read_table(Path(s.manifest_dir) / "manifest.parquet").num_rows == 0
    assert not Lake(tagged_lake).has_table("selections")


def test_select_label_loop_leaves_labeled_clusters(tagged_lake: Path):
    first = run_select(tagged_lake, 150, 1.0, 0.5, seed=3, run_id="r1")
    m1 = pq.read_table(first.manifest_path)
    picked = set(m1.column("cluster_id").to_pylist())
    add_labels(tagged_lake, first.manifest_dir)
    cands = {r["kind"]: r for r in run_select(tagged_lake, 150, 1.0, 0.5, seed=3, run_id="r2").candidates}
    before = {r["kind"]: r for r in first.candidates}
    assert cands["familiar"]["clusters"] == len(picked)
    assert cands["novel_cluster"]["clusters"] + cands["novel_singleton"]["clusters"] == (
        before["novel_cluster"]["clusters"] + before["novel_singleton"]["clusters"] - len(picked))
    m2 = pq.read_table(Path(Lake(tagged_lake).manifests_dir / "r2" / "manifest.parquet"))
    novel2 = m2.filter(pc.is_in(m2.column("reason"), pa.array(["novel_cluster", "novel_singleton"])))
    assert novel2.num_rows > 0
    assert not set(novel2.column("cluster_id").to_pylist()) & picked  # no longer novel
    assert not set(m2.column("state_id").to_pylist()) & set(m1.column("state_id").to_pylist())


def test_unclustered_states_are_refused(tmp_path: Path):
    rows = [tagged_state("L", 0, 1), tagged_state("L", 1, None)]
    write_tagged_states(tmp_path / "lake", rows)
    with pytest.raises(NotClusteredError, match=r"1 of 2 .* no cluster_id .*curation cluster"):
        run_select(tmp_path / "lake", 1, 0.5, 0.5)


def test_missing_states_table(tmp_path: Path):
    with pytest.raises(Exception, match="curation states"):
        run_select(tmp_path / "nothing", 1, 0.5, 0.5)


def test_tiny_lake_exact_manifest(tmp_path: Path):
    # α = 1, β = 1, B = total novel capacity: the selection is the whole novel pool, whatever the seed
    rows = [tagged_state("L1", 0, 7), tagged_state("L1", 1, 7), tagged_state("L2", 10, 8, novelty=2.5),
            tagged_state("L2", 30, 9, vehicle_id="v2")]
    write_tagged_states(tmp_path / "lake", rows)
    s = run_select(tmp_path / "lake", 4, 1.0, 1.0, seed=0, run_id="x")
    m = pq.read_table(s.manifest_path).sort_by("state_id")
    t0 = 1_704_067_200_000_000
    assert m.select(["state_id", "reason", "cluster_id", "novelty"]).to_pylist() == [
        {"state_id": f"L1@{t0}", "reason": "novel_cluster", "cluster_id": 7, "novelty": None},
        {"state_id": f"L1@{t0 + 1_000_000}", "reason": "novel_cluster", "cluster_id": 7, "novelty": None},
        {"state_id": f"L2@{t0 + 10_000_000}", "reason": "novel_singleton", "cluster_id": 8, "novelty": 2.5},
        {"state_id": f"L2@{t0 + 30_000_000}", "reason": "novel_singleton", "cluster_id": 9, "novelty": None},
    ]
    assert pq.read_table(Path(s.manifest_dir) / "segments.parquet").to_pylist() == [
        {"log_id": "L1", "start_us": t0 - 2_000_000, "end_us": t0 + 7_000_000, "seconds": 9.0, "states": 2},
        {"log_id": "L2", "start_us": t0 + 8_000_000, "end_us": t0 + 16_000_000, "seconds": 8.0, "states": 1},
        {"log_id": "L2", "start_us": t0 + 28_000_000, "end_us": t0 + 36_000_000, "seconds": 8.0, "states": 1},
    ]


S = 1_000_000


def _manifest(cols: dict) -> pa.Table:
    """Manifest rows with the windows given and the other columns the scenes query reads: pick
    order as given, the window's middle as the state's time, one vehicle, reason and cluster."""
    n = len(cols["log_id"])
    start = pa.array(cols["window_start_us"], pa.int64()).to_pylist()
    end = pa.array(cols["window_end_us"], pa.int64()).to_pylist()
    return pa.table({**cols, "rank": pa.array(range(n), pa.int64()), "vehicle_id": ["v1"] * n,
                     "timestamp_us": pa.array([(a + b) // 2 for a, b in zip(start, end, strict=True)], pa.int64()),
                     "reason": ["familiar"] * n, "cluster_id": pa.array([0] * n, pa.int64())})


def test_segments_merge_overlapping_and_touching_windows():
    # log A: t = 0 s and 3 s overlap, t = 11 s touches (its window starts at 9 s = 3 + 6), t = 20 s
    # is apart; log B: one window; rows in arbitrary order
    ts = {"A": [11, 0, 20, 3], "B": [5]}
    rows = [(log, f"{log}@{t}", t * S) for log, tt in ts.items() for t in tt]
    manifest = _manifest({
        "log_id": [r[0] for r in rows], "state_id": [r[1] for r in rows],
        "window_start_us": pa.array([r[2] - 2 * S for r in rows], pa.int64()),
        "window_end_us": pa.array([r[2] + 6 * S for r in rows], pa.int64()),
    })
    assert segments_table(manifest).to_pylist() == [
        {"log_id": "A", "start_us": -2 * S, "end_us": 17 * S, "seconds": 19.0, "states": 3},
        {"log_id": "A", "start_us": 18 * S, "end_us": 26 * S, "seconds": 8.0, "states": 1},
        {"log_id": "B", "start_us": 3 * S, "end_us": 11 * S, "seconds": 8.0, "states": 1},
    ]


def test_segments_gap_of_one_microsecond_splits():
    manifest = _manifest({"log_id": ["A", "A"], "state_id": ["a", "b"],
                          "window_start_us": pa.array([0, 8 * S + 1]), "window_end_us": pa.array([8 * S, 16 * S])})
    assert [r["states"] for r in segments_table(manifest).to_pylist()] == [1, 1]


def test_the_fixed_test_split_is_never_selected(tmp_path):
    """States of test-split logs (the retraining job's evaluation set) are left out of selection."""

    from curation.lake import Lake
    from curation.retrain.data import test_split_mask
    from curation.select import run_select
    from curation.select.testing import tagged_state, write_tagged_states

    rows = [tagged_state(f"log-{i:03d}", t, cluster_id=i % 7) for i in range(60) for t in (10.0, 10.5)]
    lake = write_tagged_states(tmp_path / "lake", rows)
    log_ids = [r["log_id"] for r in rows]
    in_test = test_split_mask(log_ids)
    assert 0 < in_test.sum() < len(rows)  # the fixture has logs on both sides of the split
    s = run_select(lake, budget=len(rows), alpha=0.5, beta=1.0, seed=0)
    assert s.counts["excluded_test_states"] == int(in_test.sum())
    picked = set(Lake(lake.root).read("selections").column("log_id").to_pylist())
    assert picked == {lg for lg, t in zip(log_ids, in_test, strict=True) if not t}
    s0 = run_select(lake, budget=len(rows), alpha=0.5, beta=1.0, seed=0, test_share=0.0)
    assert s0.counts["excluded_test_states"] == 0 and s0.counts["selected"] == len(rows)
