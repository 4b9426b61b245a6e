"""Stage 3: ``curation select`` — pick the next annotation batch and write its manifest.

``run_select`` reads the tagged ``trajectory_states`` and the ``labels`` table, runs the budgeted
selection of SPEC §6 (:func:`curation.select.algorithm.select`) and writes

- ``<lake>/manifests/<run_id>/`` (built under a temporary name, then renamed: all or nothing; on an
  object store, which cannot rename, written in place with ``summary.json`` and
  ``retrain_job.json`` last, so a folder without them is an interrupted write):
  ``manifest.parquet`` / ``manifest.jsonl`` (one row per selected state), ``segments.parquet`` /
  ``segments.jsonl`` (the windows merged into scene segments per log), ``summary.json`` and
  ``retrain_job.json``;
- one row per selected state in ``selections`` (one commit) and one row in ``runs``.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import shutil
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation import sqlfiles
from curation.cluster.unique import unique_ints
from curation.errors import LakeError
from curation.failpoints import failpoint
from curation.lake import Lake, Location, is_url, join, location, new_run_id, record_run
from curation.select.algorithm import REASONS, ROUNDING_EPS, NotClusteredError, SelectConfig, select
from curation.select.counts import PICK_COLUMNS, counts_pool, picks_from_counts
from curation.tables import SELECTIONS
from curation.tagged import tagged_states

log = logging.getLogger(__name__)

#: the annotation window around a selected keyframe (SPEC §2: 2 s of past, 6 s of future)
WINDOW_BEFORE_US = 2_000_000
WINDOW_AFTER_US = 6_000_000

_STATE_COLUMNS = PICK_COLUMNS
_EXAMPLES = 5


@dataclass
class SelectSummary:
    """The outcome of one ``select`` run (also what ``summary.json`` and the ``runs`` row hold)."""

    run_id: str
    lake: str
    manifest_dir: str
    config: SelectConfig
    counts: dict[str, Any] = field(default_factory=dict)  # selected, by reason, segments, …
    candidates: list[dict[str, Any]] = field(default_factory=list)  # candidate_summary.sql rows
    segments: int = 0
    segment_seconds: float = 0.0
    states_version: int | None = None
    labels_version: int | None = None
    selections_version: int | None = None  # set after the manifest is written (not in summary.json)
    created_at: str = ""
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def selected(self) -> int:
        return int(self.counts.get("selected", 0))

    @property
    def manifest_path(self) -> str:
        return str(join(location(self.manifest_dir), "manifest.parquet"))

    def to_dict(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "lake": self.lake,
            "manifest_dir": self.manifest_dir,
            "manifest": self.manifest_path,
            **self.config.to_dict(),
            "counts": self.counts,
            "candidates": self.candidates,
            "segments": self.segments,
            "segment_seconds": self.segment_seconds,
            "trajectory_states_version": self.states_version,
            "labels_version": self.labels_version,
            "created_at": self.created_at,
            "timings": {k: round(v, 4) for k, v in self.timings.items()},
        }


def labeled_mask(lake: Lake, state_ids: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """(n,) bool: which of ``state_ids`` are in the ``labels`` table."""
    labels = lake.read("labels", columns=["state_id"]).column("state_id")
    if len(labels) == 0:
        return np.zeros(len(state_ids), bool)
    return np.asarray(pc.is_in(state_ids, value_set=labels.combine_chunks().unique()).to_numpy(zero_copy_only=False))


def run_select(
    lake: Lake | str,
    budget: int,
    alpha: float,
    beta: float,
    seed: int = 0,
    run_id: str | None = None,
    test_share: float | None = None,
) -> SelectSummary:
    """Select ``budget`` states for annotation (SPEC §6) and write the manifest (SPEC §7).

    States of the fixed test split of the retraining job (whole logs, by a stable hash of log_id;
    ``test_share`` of them, default ``curation.splits.DEFAULT_TEST_SHARE``; 0 disables) are
    never selected: they are left out before the algorithm runs, and cluster sizes (hence
    singletons and depth caps) count the selectable states only.
    """
    from curation.splits import DEFAULT_TEST_SHARE

    test_share = DEFAULT_TEST_SHARE if test_share is None else float(test_share)
    cfg = SelectConfig(budget=budget, alpha=alpha, beta=beta, seed=seed)
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    run_id = run_id or new_run_id()
    started = dt.datetime.now(dt.UTC)
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    states_dt = lake.delta("trajectory_states")
    if states_dt is None:
        raise LakeError(f"no trajectory_states table in {lake.root}: run `curation states` and "
                        "`curation cluster` first", lake=str(lake.root), table="trajectory_states")
    final_dir = join(lake.manifests_dir, run_id)
    if lake.exists(final_dir):
        raise LakeError(f"manifest folder {final_dir} already exists (run_id {run_id!r} was used before)",
                        lake=str(lake.root))

    states_version = states_dt.version()
    labels_version = lake.version("labels")
    got = _by_counts(lake, cfg, test_share, timings)
    path = "counts"
    if got is None:
        got = _by_scan(lake, cfg, test_share, timings)
        path = "scan"
    t0 = time.perf_counter()
    candidates = candidate_summary(got.per_cluster, cfg.beta)
    timings["candidates_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    manifest = manifest_table(got.picked, got.reasons, cfg)
    segments = segments_table(manifest)
    timings["manifest_s"] = time.perf_counter() - t0

    n_sel, n_lab = int(pc.sum(got.per_cluster.column("size")).as_py() or 0), \
        int(pc.sum(got.per_cluster.column("n_labeled")).as_py() or 0)
    counts: dict[str, Any] = {"selected": len(got.reasons), **got.reason_counts(), "states": n_sel,
                              "excluded_test_states": got.excluded, "test_share": test_share,
                              "labeled": n_lab, "unlabeled": n_sel - n_lab, "novel_target": got.novel_target,
                              "familiar_target": got.familiar_target, "path": path}
    created = dt.datetime.now(dt.UTC)
    seconds = float(pc.sum(segments.column("seconds")).as_py() or 0.0)
    summary = SelectSummary(
        run_id=run_id, lake=str(lake.root), manifest_dir=str(final_dir), config=cfg, counts=counts,
        candidates=candidates, segments=segments.num_rows, segment_seconds=round(seconds, 6),
        states_version=states_version, labels_version=labels_version,
        created_at=created.isoformat().replace("+00:00", "Z"), timings=timings,
    )

    t0 = time.perf_counter()
    write_manifest(lake, final_dir, manifest, segments, summary)
    timings["write_manifest_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    rows = manifest.select(["rank", "state_id", "log_id", "timestamp_us", "reason", "cluster_id", "novelty",
                            "alpha", "beta", "budget", "seed"])
    rows = rows.append_column("run_id", pa.array([run_id] * rows.num_rows, pa.string()))
    rows = rows.append_column("selected_at", pa.array([created] * rows.num_rows, pa.timestamp("us", tz="UTC")))
    if rows.num_rows:
        summary.selections_version = lake.write("selections", rows.cast(_schema_for(rows, SELECTIONS)),
                                                mode="append", description=f"selection {run_id}")
    timings["write_selections_s"] = time.perf_counter() - t0
    failpoint("select.committed")
    timings["total_s"] = time.perf_counter() - t_all
    _record_run(lake, summary, started)
    log.info("select run %s: %d states (%s), %d segments, manifest %s", run_id, len(got.reasons),
             ", ".join(f"{k}={v}" for k, v in got.reason_counts().items()), segments.num_rows, final_dir)
    return summary


@dataclass
class _Picked:
    """A selection's picks (in rank order) and the clusters it drew from."""

    picked: pa.Table        # columns of curation.select.counts.PICK_COLUMNS
    reasons: np.ndarray
    novel_target: int
    familiar_target: int
    per_cluster: pa.Table   # cluster_id, size, n_labeled of the selectable states
    excluded: int           # states of the test split

    def reason_counts(self) -> dict[str, int]:
        return {r: int((self.reasons == r).sum()) for r in REASONS}


def _by_counts(lake: Lake, cfg: SelectConfig, test_share: float, timings: dict[str, float]) -> _Picked | None:
    """The selection from the clustering summary's counts and the drawn clusters' members
    (:mod:`curation.select.counts`), or None when those cannot be trusted."""
    t0 = time.perf_counter()
    pool = counts_pool(lake, test_share)
    timings["read_s"] = time.perf_counter() - t0
    if pool is None:
        return None
    t0 = time.perf_counter()
    got = picks_from_counts(lake, pool, cfg)
    timings["select_s"] = time.perf_counter() - t0
    if got is None:
        return None
    picked, why, p = got
    return _Picked(picked, why, p.novel_target, p.familiar_target, pool.per_cluster(), pool.test_states)


def _by_scan(lake: Lake, cfg: SelectConfig, test_share: float, timings: dict[str, float]) -> _Picked:
    """The selection over every tagged state of the lake (:func:`curation.select.algorithm.select`)."""
    from curation.splits import test_split_mask

    t0 = time.perf_counter()
    states = tagged_states(lake, columns=_STATE_COLUMNS)
    _require_clustered(states, lake)
    n_all = states.num_rows
    if test_share > 0 and n_all:
        states = states.filter(pa.array(~test_split_mask(states.column("log_id"), test_share)))
        ids = np.asarray(states.column("cluster_id").combine_chunks(), dtype=np.int64)
        _, inv, cnt = unique_ints(ids, return_inverse=True, return_counts=True)
        states = states.set_column(states.schema.get_field_index("is_singleton"), "is_singleton",
                                   pa.array(cnt[inv.ravel()] == 1))
    labeled = labeled_mask(lake, states.column("state_id"))
    timings["read_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sel = select(states.column("state_id"), states.column("cluster_id"), states.column("is_singleton"),
                 labeled, cfg.budget, cfg.alpha, cfg.beta, cfg.seed)
    timings["select_s"] = time.perf_counter() - t0
    cid = np.asarray(states.column("cluster_id").combine_chunks(), np.int64)
    uniq, inv = unique_ints(cid, return_inverse=True)
    per_cluster = pa.table({"cluster_id": uniq,
                            "size": np.bincount(inv.ravel(), minlength=len(uniq)).astype(np.int64),
                            "n_labeled": np.bincount(inv.ravel(), weights=labeled, minlength=len(uniq)).astype(np.int64)})
    picked = states.take(pa.array(sel.indices, pa.int64())).select(PICK_COLUMNS)
    return _Picked(picked, sel.reasons, sel.novel_target, sel.familiar_target, per_cluster, n_all - states.num_rows)


def candidate_summary(per_cluster: pa.Table, beta: float) -> list[dict[str, Any]]:
    """Rows of ``sql/select/candidate_summary.sql`` (one per kind of cluster) at selection time, from
    the selectable states' counts per cluster (cluster_id, size, n_labeled)."""
    con = duckdb.connect(":memory:")
    try:
        con.register("clusters", per_cluster.select(["cluster_id", "size", "n_labeled"]))
        _set(con, {"beta": float(beta), "eps": ROUNDING_EPS})
        return [dict(r) for r in con.sql(sqlfiles.load("select/candidate_summary")).to_arrow_table().to_pylist()]
    finally:
        con.close()


def manifest_table(picked: pa.Table, reasons: np.ndarray, cfg: SelectConfig) -> pa.Table:
    """One row per selected state (``picked``, in selection order; ``rank`` 0-based)."""
    k = picked.num_rows
    t = picked.column("timestamp_us")
    return pa.table(
        {
            "rank": pa.array(np.arange(k, dtype=np.int64)),
            "state_id": picked.column("state_id"),
            "log_id": picked.column("log_id"),
            "vehicle_id": picked.column("vehicle_id"),
            "date": picked.column("date"),
            "timestamp_us": t,
            "reason": pa.array(reasons.tolist(), pa.string()),
            "cluster_id": picked.column("cluster_id"),
            "novelty": picked.column("novelty").cast(pa.float64()),
            "window_start_us": pc.subtract(t, WINDOW_BEFORE_US),
            "window_end_us": pc.add(t, WINDOW_AFTER_US),
            "alpha": pa.array([cfg.alpha] * k, pa.float64()),
            "beta": pa.array([cfg.beta] * k, pa.float64()),
            "budget": pa.array([cfg.budget] * k, pa.int64()),
            "seed": pa.array([cfg.seed] * k, pa.int64()),
        }
    )


def segments_table(manifest: pa.Table) -> pa.Table:
    """Scene segments (``sql/select/scenes.sql``): merged windows per log, ordered by log and start."""
    out = scenes_table(manifest).select(["log_id", "start_us", "end_us", "seconds", "states"])
    return out.cast(pa.schema([("log_id", pa.string()), ("start_us", pa.int64()), ("end_us", pa.int64()),
                               ("seconds", pa.float64()), ("states", pa.int64())]))


def scenes_table(manifest: pa.Table) -> pa.Table:
    """One row per scene segment (``sql/select/scenes.sql``) with its vehicle, states, reasons and
    clusters (those of its first pick first)."""
    con = duckdb.connect(":memory:")
    try:
        con.register("manifest", manifest.select(["rank", "state_id", "log_id", "vehicle_id", "timestamp_us", "reason",
                                                  "cluster_id", "window_start_us", "window_end_us"]))
        return con.sql(sqlfiles.load("select/scenes")).to_arrow_table()
    finally:
        con.close()


def write_manifest(lake: Lake, final_dir: Location, manifest: pa.Table, segments: pa.Table,
                   summary: SelectSummary) -> None:
    """Write the manifest folder under a temporary name in ``manifests/`` and rename it into place
    (on an object store: in place, ``summary.json`` and ``retrain_job.json`` last)."""
    in_place = is_url(final_dir)
    if in_place:
        folder: Location = final_dir
    else:
        lake.makedirs(lake.manifests_dir)
        folder = join(lake.manifests_dir, f".tmp-{summary.run_id}-{uuid.uuid4().hex[:8]}")
        Path(folder).mkdir()
    try:
        lake.write_parquet(join(folder, "manifest.parquet"), manifest)
        write_jsonl(manifest, join(folder, "manifest.jsonl"), lake)
        lake.write_parquet(join(folder, "segments.parquet"), segments)
        write_jsonl(segments, join(folder, "segments.jsonl"), lake)
        lake.write_text(join(folder, "summary.json"),
                        json.dumps(summary.to_dict(), indent=2, sort_keys=True, default=str) + "\n")
        manifest_file = join(final_dir, "manifest.parquet")
        job = {
            "manifest": str(manifest_file),
            "lake": str(lake.root),
            "command": f"curation retrain --lake {lake.root} --manifest {manifest_file}",
        }
        lake.write_text(join(folder, "retrain_job.json"), json.dumps(job, indent=2) + "\n")
        if not in_place:
            os.rename(folder, final_dir)
    except BaseException:
        if in_place:
            lake.remove(folder, recursive=True)
        else:
            shutil.rmtree(folder, ignore_errors=True)
        raise


def write_jsonl(table: pa.Table, path: Location, lake: Lake) -> None:
    with lake.open(path, "w") as f:
        for row in table.to_pylist():
            f.write(json.dumps(row, default=json_default, sort_keys=False) + "\n")


def json_default(v: Any) -> Any:
    if isinstance(v, (dt.date, dt.datetime)):
        return v.isoformat()
    raise TypeError(f"not JSON serialisable: {v!r}")


def _require_clustered(states: pa.Table, lake: Lake) -> None:
    cid = states.column("cluster_id")
    if cid.null_count:
        missing = states.filter(pc.is_null(cid)).column("state_id").slice(0, _EXAMPLES).to_pylist()
        raise NotClusteredError(
            f"{cid.null_count} of {states.num_rows} trajectory-states in {lake.root} have no cluster_id "
            f"(e.g. {', '.join(missing)}): run `curation cluster --lake {lake.root}` before `curation select`"
        )


def _set(con: duckdb.DuckDBPyConnection, values: dict[str, Any]) -> None:
    for name, value in values.items():
        # SET VARIABLE takes a bound value; the name is one of ours, never user input
        con.execute(f"SET VARIABLE {name} = ?", [value])


def _schema_for(t: pa.Table, schema: pa.Schema) -> pa.Schema:
    return pa.schema([schema.field(n) for n in t.column_names]).remove_metadata()


def _record_run(lake: Lake, s: SelectSummary, started: dt.datetime) -> None:
    record_run(lake, s.run_id, "select", "success", started,
               params=s.config.to_dict() | {"manifest": s.manifest_dir, "trajectory_states_version": s.states_version,
                                            "labels_version": s.labels_version},
               counts=s.counts | {"segments": s.segments, "segment_seconds": s.segment_seconds}, timings=s.timings)
