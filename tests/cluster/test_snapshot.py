"""The summary's snapshot beside ``micro_cluster_versions`` and the record of which labels its
counts count: a night that starts from them gives exactly what a night that reads the Delta table
and recounts the labels gives, and neither is used once the table or the labels moved on. And the
summary stored as appended versions of its rows reads back as the summary rewritten every night."""
from __future__ import annotations

import datetime as dt
import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from curation.cluster import StreamConfig
from curation.cluster.snapshot import SNAPSHOT_DIR, load_snapshot, save_snapshot
from curation.cluster.stage import LABELS_COUNTED, labeled_per_micro, labels_counted, load_summary, run_cluster
from curation.cluster.store import VERSIONS, StoredRows, _by_revision, read_micro_clusters, summary_metadata
from curation.lake import Lake
from curation.select.counts import counts_pool
from curation.splits import DEFAULT_TEST_SHARE
from curation.states import run_states
from curation.synth import SynthConfig, synthesize
from curation.tag import run_tag

COARSE = StreamConfig(exact_max_states=500, exact_max_pairs=0)
DAYS = ["2024-01-01", "2024-01-02", "2024-01-03"]


@pytest.fixture(scope="module")
def three_days(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("snap") / "lake"
    synthesize(root, SynthConfig(vehicles=2, days=3, seed=12, rows_target=45_000))
    return root


def _add_day(src: Path, lake: Path, d: str) -> None:
    shutil.copytree(src / "drive_logs" / f"date={d}", lake / "drive_logs" / f"date={d}")


def _label_some(lake: Lake, k: int, seed: int, *, behind_the_back: bool) -> None:
    """Label k random clustered states: recorded as ``labels add`` does then re-tagged (``run_tag``),
    or written straight to ``labels`` (another tool), leaving the summary's counts behind."""
    ids = lake.read("assignments", columns=["state_id"]).column("state_id").to_numpy(zero_copy_only=False)
    pick = np.random.default_rng(seed).choice(len(ids), size=k, replace=False)
    st = lake.read("trajectory_states", columns=["state_id", "log_id", "timestamp_us"])
    rows = st.filter(pa.compute.is_in(st.column("state_id"), value_set=pa.array(ids[pick])))
    n = rows.num_rows
    lake.write("labels", pa.table({
        "state_id": rows.column("state_id"), "log_id": rows.column("log_id"),
        "timestamp_us": rows.column("timestamp_us"),
        "labeled_at": pa.array([dt.datetime(2024, 2, 1, tzinfo=dt.UTC)] * n, pa.timestamp("us", tz="UTC")),
        "manifest_run_id": pa.array([None] * n, pa.string()), "source": pa.array(["test"] * n, pa.string()),
        "run_id": pa.array(["test"] * n, pa.string())}), mode="append")
    if not behind_the_back:
        run_tag(lake)


def _tables(lake: Lake) -> dict[str, pa.Table]:
    drops = {"micro_clusters": ["created_run", "updated_run"], "assignments": ["run_id", "states_run_id"],
             "clusters": ["first_seen_run", "first_seen_at", "last_seen_run", "last_seen_at"]}
    out = {}
    for name, drop in drops.items():
        t = (read_micro_clusters(lake) if name == "micro_clusters" else lake.read(name)).drop_columns(drop)
        out[name] = t.sort_by("state_id" if name == "assignments" else t.column_names[0])
    return out


def _from_delta(lake: Lake) -> StoredRows:
    """The summary's rows as the Delta table holds them (the snapshot passed over)."""
    return StoredRows(lake, _by_revision(lake.read(VERSIONS)))


@pytest.mark.parametrize("behind_the_back", [False, True])
def test_nights_from_the_snapshot_equal_nights_from_the_delta_table(three_days: Path, tmp_path: Path,
                                                                    caplog: pytest.LogCaptureFixture,
                                                                    behind_the_back: bool) -> None:
    """Three nights of an approximate summary, labels added after nights 1 and 2: starting from the
    snapshot (and the summary's own labeled counts where they are current) or from the Delta
    table with every snapshot deleted gives the same tables, and the counts equal a recount."""
    lakes = {}
    for kind in ("snapshot", "delta"):
        root = tmp_path / kind
        lake = Lake(root)
        for i, d in enumerate(DAYS):
            _add_day(three_days, root, d)
            run_states(root)
            if kind == "delta":
                shutil.rmtree(root / SNAPSHOT_DIR, ignore_errors=True)
            elif i:
                assert load_snapshot(lake) is not None
                assert labels_counted(lake) == (not behind_the_back)
            caplog.clear()
            with caplog.at_level(logging.INFO, logger="curation.cluster.snapshot"):
                s = run_cluster(root, config=COARSE)
            assert s.mode == ("incremental" if i else "rebuild")
            assert "stale" not in caplog.text     # labels written elsewhere leave micro_clusters as it was
            snap = load_snapshot(lake)
            assert snap is not None and labels_counted(lake)
            assert StoredRows(lake, snap.parts).current().equals(_from_delta(lake).current())
            n_lab = _from_delta(lake).current(["n_labeled"]).column("n_labeled").to_numpy()
            assert np.array_equal(n_lab, labeled_per_micro(lake, len(n_lab)))
            if i < 2:
                _label_some(lake, 40, seed=i, behind_the_back=behind_the_back)
        lakes[kind] = _tables(lake)
    for name in lakes["delta"]:
        assert lakes["snapshot"][name].equals(lakes["delta"][name]), name


def _one_night(src: Path, tmp_path: Path) -> tuple[Path, Lake]:
    root = tmp_path / "lake"
    _add_day(src, root, DAYS[0])
    run_states(root)
    run_cluster(root, config=COARSE)
    return root, Lake(root)


def test_a_snapshot_the_table_moved_past_is_not_used(three_days: Path, tmp_path: Path,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    root, lake = _one_night(three_days, tmp_path)
    snap = load_snapshot(lake)
    assert snap is not None and snap.digest is not None
    assert sum(p.num_rows for p in snap.parts) == lake.read(VERSIONS).num_rows
    # another writer appends a version of micro-cluster 0 (its typicality changed): the snapshot is stale
    t = lake.read(VERSIONS).sort_by("micro_id").slice(0, 1)
    t = t.set_column(t.schema.get_field_index("typicality"), "typicality", pa.array([123.0]))
    t = t.set_column(t.schema.get_field_index("revision"), "revision", pa.array([t.column("revision")[0].as_py() + 1]))
    lake.write(VERSIONS, t, mode="append")
    with caplog.at_level(logging.INFO, logger="curation.cluster.snapshot"):
        assert load_snapshot(lake) is None
    assert "stale" in caplog.text
    assert read_micro_clusters(lake, ["typicality"]).column("typicality")[0].as_py() == 123.0
    # nor does the record of counted labels survive another writer
    assert LABELS_COUNTED not in summary_metadata(lake) and not labels_counted(lake)


def _owns_its_memory(a: np.ndarray) -> bool:
    """Whether ``a`` is numpy's own memory (or a view of it), not a view of an Arrow buffer."""
    while isinstance(a.base, np.ndarray):
        a = a.base
    return a.base is None


def test_the_loaded_summary_holds_no_view_of_the_memory_mapped_snapshot(three_days: Path, tmp_path: Path) -> None:
    """Every array of the loaded summary is a copy: a view of the mapped file would keep all of it
    (1.2 GB at 2.6M micro-clusters) mapped and resident while the night runs. Both as one record
    batch (the file ``run_tag`` writes) and as several."""
    root, lake = _one_night(three_days, tmp_path)
    snap = load_snapshot(lake)
    assert snap is not None
    for parts in ([t.combine_chunks() for t in snap.parts], snap.parts):
        p = load_summary(lake, 1.0, StoredRows(lake, parts), reserve=10)
        s = p.summary
        arrays = {"weight": s.weight, "linear": s.linear, "square": s.square, "rmax": s.rmax,
                  "first_day": s.first_day, "last_day": s.last_day, "cluster_id": p.cluster_id,
                  "typicality": p.typicality, "n_test": p.n_test, "n_labeled": p.n_labeled}
        assert all(a is not None and _owns_its_memory(a) for a in arrays.values()), \
            [k for k, a in arrays.items() if a is None or not _owns_its_memory(a)]
        assert np.array_equal(p.cluster_id, lake.read(VERSIONS).sort_by("micro_id").column("cluster_id"))
        # the representatives (one Arrow string array) lie in none of the file's buffers either
        mapped = [(b.address, b.address + b.size) for t in parts for c in t.column("representative_state_id").chunks
                  for b in c.buffers() if b is not None]
        for b in s.representative.buffers():
            assert b is None or all(b.address + b.size <= lo or b.address >= hi for lo, hi in mapped)
        stored = lake.read(VERSIONS).sort_by("micro_id").column("representative_state_id")
        assert s.representative.to_pylist() == stored.to_pylist()


def test_a_vacuum_keeps_the_snapshot_and_the_labels_record(three_days: Path, tmp_path: Path) -> None:
    """The nightly vacuum commits VACUUM START / END to the summary's tables (and may to ``labels``):
    no data changes, so the next night still starts from the snapshot and the summary's counts."""
    from curation.nightly import vacuum_rewritten

    root, lake = _one_night(three_days, tmp_path)
    _label_some(lake, 30, seed=2, behind_the_back=False)
    run_tag(lake, with_typicality=True)      # every row rewritten: the files it replaced are the vacuum's
    version = lake.version(VERSIONS)
    assert load_snapshot(lake) is not None and labels_counted(lake)
    vacuum_rewritten(lake, 0)
    lake.vacuum("labels", 0)
    assert lake.version(VERSIONS) == version + 2
    assert load_snapshot(lake) is not None and labels_counted(lake)


def test_a_torn_or_foreign_snapshot_falls_back_to_the_table(three_days: Path, tmp_path: Path,
                                                            caplog: pytest.LogCaptureFixture) -> None:
    root, lake = _one_night(three_days, tmp_path)
    meta = json.loads((root / SNAPSHOT_DIR / f"{VERSIONS}.json").read_text())
    arrow = root / SNAPSHOT_DIR / meta["parts"][-1]["file"]
    arrow.write_bytes(arrow.read_bytes()[: arrow.stat().st_size // 2])
    with caplog.at_level(logging.WARNING, logger="curation.cluster.snapshot"):
        assert load_snapshot(lake) is None
    assert "could not be read" in caplog.text
    # a snapshot of another table version is never published
    t = lake.read(VERSIONS)
    assert not save_snapshot(lake, t, lake.version(VERSIONS) - 1, None)
    assert save_snapshot(lake, t, lake.version(VERSIONS), None)
    assert load_snapshot(lake) is not None
    assert [p.name.endswith(".arrow") for p in (root / SNAPSHOT_DIR).iterdir()].count(True) == 1


def test_selection_counts_from_the_summary_equal_the_join(three_days: Path, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """The selection's labeled counts per cluster from ``micro_clusters.n_labeled`` (current) equal
    those from labels joined with assignments, with labeled states of the test split among them."""
    root = tmp_path / "lake"
    for d in DAYS[:2]:
        _add_day(three_days, root, d)
    run_states(root)
    run_cluster(root, config=COARSE)
    lake = Lake(root)
    _label_some(lake, 300, seed=5, behind_the_back=False)
    assert labels_counted(lake)
    fast = counts_pool(lake, DEFAULT_TEST_SHARE)
    import curation.cluster.stage as stage

    monkeypatch.setattr(stage, "labels_counted", lambda lake: False)
    slow = counts_pool(lake, DEFAULT_TEST_SHARE)
    assert fast is not None and slow is not None
    assert fast.per_cluster().equals(slow.per_cluster())
    assert int(np.sum(fast.n_labeled)) > 0


#: how the summary's rows are stored: rewritten whole every run, appended and never compacted,
#: appended and compacted by segments of 64 micro-clusters
POLICIES = {"rewrite": {"compact_share": 0.0}, "append": {"compact_share": 100.0},
            "segments": {"compact_share": 0.5, "compact_segment": 64}}


def test_rows_appended_night_by_night_read_back_as_rewritten_ones(three_days: Path, tmp_path: Path) -> None:
    """Three nights with labels added between them: a summary whose every night appends only the
    rows it changed (never compacted), or appends them and compacts some segments, read back from
    its snapshot or its Delta table, equals the summary rewritten whole every night
    (``compact_share = 0``), row for row; the appending nights wrote fewer rows than the summary
    holds, and the compacting ones kept the superseded rows within ``compact_share``."""
    lakes: dict[str, Lake] = {}
    compacted = 0.0
    for name, policy in POLICIES.items():
        root = tmp_path / name
        lake = Lake(root)
        for i, d in enumerate(DAYS):
            _add_day(three_days, root, d)
            run_states(root)
            s = run_cluster(root, config=StreamConfig(**{**COARSE.to_dict(), **policy}))
            m, written, stored = s.counts["micro_clusters"], s.timings["summary_rows_written"], lake.read(VERSIONS).num_rows
            if name == "rewrite" or i == 0:
                assert stored == m and (written == m if i == 0 else written >= m)
            elif name == "append":
                assert written < m < stored
            else:
                compacted += s.timings["segments_compacted"]
                assert m <= stored <= 1.5 * m
            if i < 2:
                _label_some(lake, 40, seed=i, behind_the_back=False)
        lakes[name] = lake
        snap = load_snapshot(lake)
        assert snap is not None and StoredRows(lake, snap.parts).current().equals(_from_delta(lake).current())
        # the columns as arrays, from the appended parts (copied row by row), equal the rows as a table
        rows, table = StoredRows(lake, snap.parts), _from_delta(lake).current()
        want = np.asarray(table.column("linear").combine_chunks().flatten(), np.float64).reshape(-1, 27)
        assert np.array_equal(rows.matrix("linear", 27, reserve=5), want)
        assert np.array_equal(rows.array("weight", np.float64), table.column("weight").to_numpy())
    assert compacted > 0
    a, b = lakes["rewrite"], lakes["append"]
    versions = b.read(VERSIONS)
    assert versions.num_rows > len(set(versions.column("micro_id").to_pylist()))   # versions appended
    snap = load_snapshot(b)
    assert snap is not None and len(snap.parts) == 5       # 3 nights, 2 runs of run_tag
    ta = _tables(a)
    runs = {k: [r["run_id"] for r in sorted(v.read("runs").to_pylist(), key=lambda r: r["started_at"])]
            for k, v in lakes.items()}
    for other in ("append", "segments"):
        tb = _tables(lakes[other])
        for name in ta:
            assert ta[name].equals(tb[name]), (other, name)
        # a row's updated_run is the run that last changed it: the same runs on both lakes, by position
        ua = [runs["rewrite"].index(r) for r in read_micro_clusters(a, ["updated_run"]).column("updated_run").to_pylist()]
        ub = [runs[other].index(r) for r in read_micro_clusters(lakes[other], ["updated_run"]).column("updated_run")
              .to_pylist()]
        assert ua == ub, other


def _two_nights(src: Path, tmp_path: Path, names: tuple[str, ...]) -> dict[str, Path]:
    """Lakes named ``names``, each with the first two days clustered night by night."""
    roots = {k: tmp_path / k for k in names}
    for root in roots.values():
        for d in DAYS[:2]:
            _add_day(src, root, d)
            run_states(root)
            run_cluster(root, config=COARSE)
    return roots


def test_a_lake_in_the_one_table_layout_carries_on_incrementally(three_days: Path, tmp_path: Path) -> None:
    """A lake whose summary is still the retired one-table ``micro_clusters`` (novelty in its rows):
    SQL and the readers see it as it is, the next night absorbs into it (no rebuild) and writes the
    summary's tables of now, and the result equals a lake that never had the old layout."""
    import shutil as sh

    from curation.cluster.store import NOVELTY, RETIRED, summary_table
    from curation.shell import connect_lake

    def sql(root: Path, query: str) -> pa.Table:
        con, _ = connect_lake(root)
        return con.sql(query).to_arrow_table()

    roots = _two_nights(three_days, tmp_path, ("new", "old"))
    old = Lake(roots["old"])
    from deltalake import write_deltalake
    write_deltalake(str(old.table_path(RETIRED)), read_micro_clusters(old), mode="overwrite")
    for name in (VERSIONS, NOVELTY):
        sh.rmtree(old.table_path(name))
    sh.rmtree(roots["old"] / SNAPSHOT_DIR)
    assert summary_table(old) == RETIRED
    assert sql(roots["old"], "SELECT count(*) AS n FROM micro_clusters").column("n")[0].as_py() == \
        read_micro_clusters(Lake(roots["new"])).num_rows
    for root in roots.values():
        _add_day(three_days, root, DAYS[2])
        run_states(root)
        assert run_cluster(root, config=COARSE).mode == "incremental"
    assert summary_table(old) == VERSIONS and not old.has_table(RETIRED)
    ta, tb = _tables(Lake(roots["new"])), _tables(old)
    for name in ta:
        assert ta[name].equals(tb[name]), name
    got = sql(roots["old"], "SELECT * FROM micro_clusters ORDER BY micro_id")
    assert got.equals(read_micro_clusters(old).cast(got.schema))
    assert sql(roots["old"], "SELECT count(*) AS n FROM micro_cluster_versions").column("n")[0].as_py() == got.num_rows


def test_a_versions_table_not_in_segments_is_written_whole_once_then_compacts_by_segment(
        three_days: Path, tmp_path: Path) -> None:
    """A versions table written before it was partitioned by segment (no ``segment`` column): the
    next night reads it, absorbs into it incrementally and writes it whole in segments; the
    tables then equal those of a lake that was always in segments."""
    from deltalake import DeltaTable, write_deltalake

    roots = _two_nights(three_days, tmp_path, ("segments", "flat"))
    flat = Lake(roots["flat"])
    rows = flat.read(VERSIONS).drop_columns(["segment"])
    shutil.rmtree(flat.table_path(VERSIONS))
    write_deltalake(str(flat.table_path(VERSIONS)), rows)
    assert DeltaTable(str(flat.table_path(VERSIONS))).metadata().partition_columns == []
    for root in roots.values():
        _add_day(three_days, root, DAYS[2])
        run_states(root)
        s = run_cluster(root, config=COARSE)
        assert s.mode == "incremental"
        if root == roots["flat"]:
            assert s.timings["summary_rows_written"] == s.counts["micro_clusters"]    # written whole
    assert DeltaTable(str(flat.table_path(VERSIONS))).metadata().partition_columns == ["segment"]
    ta, tb = _tables(Lake(roots["segments"])), _tables(flat)
    for name in ta:
        assert ta[name].equals(tb[name]), name
