"""The nightly job: new drive-log partitions → states → the clustering summary updated with the night's states, with tags →
selection under the configured budget → manifest and retraining job spec.

Every table change is a Delta commit made by its stage, and every stage is idempotent, so a run
that dies leaves the previous versions readable and the next run finishes the work:

- states: a partition is recorded as consumed (``runs.partitions``) only after its states commit;
- cluster: states not yet in ``assignments`` are absorbed by the next run (an interrupted run is
  detected and the summary rebuilt);
- select: a selection is made whenever states were built after the last successful selection
  (run ids sort by time), so a night that died before selecting selects on the rerun, and a night
  that succeeded selects nothing new.

Exit codes for schedulers: 0 work done, 3 nothing new, 4 another run holds the lake's lock,
2 bad configuration, 1 failure.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import pyarrow.compute as pc

from curation.errors import EXIT_NOTHING_NEW, EXIT_OK
from curation.failpoints import failpoint
from curation.lake import Lake, new_run_id, record_run
from curation.logs import run_context
from curation.nightly.config import NightlyConfig, RunSection, load_config
from curation.nightly.lock import EXIT_LOCKED, LakeLock, LockedError
from curation.progress import ProgressFn
from curation.runtime import reuse_freed_memory

__all__ = ["EXIT_LOCKED", "LockedError", "NightlyConfig", "NightlySummary", "load_config", "run_nightly"]

log = logging.getLogger(__name__)


@dataclass
class NightlySummary:
    run_id: str
    lake: str
    exit_code: int
    steps: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def nothing_new(self) -> bool:
        return self.exit_code == EXIT_NOTHING_NEW

    def to_dict(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "lake": self.lake, "exit_code": self.exit_code, "steps": self.steps,
                "timings": {k: round(v, 4) for k, v in self.timings.items()}}


def _last_success(lake: Lake, command: str) -> str | None:
    runs = lake.read("runs", columns=["run_id", "command", "status"])
    ok = runs.filter(pc.and_(pc.equal(runs.column("command"), command), pc.equal(runs.column("status"), "success")))
    return None if ok.num_rows == 0 else pc.max(ok.column("run_id")).as_py()


def _last_selection(lake: Lake) -> str | None:
    """The newest selection: its ``selections`` commit is the marker (a run that died after it but
    before its run record still counts), else the newest successful select run (B = 0 writes none)."""
    sel = lake.read("selections", columns=["run_id"]).column("run_id")
    last = pc.max(sel).as_py() if len(sel) else None
    ok = _last_success(lake, "select")
    return max(x for x in (last, ok) if x is not None) if (last or ok) else None


# what a night says about curated states whose input is gone (see curation.states.run_states)
_KEPT_COUNTS = ("states_kept_without_input", "dates_without_input", "states_pruned", "labels_orphaned",
                "logs_under_several_vehicles")


def _state_count(lake: Lake) -> int:
    t = lake.delta("trajectory_states")
    return 0 if t is None else int(t.to_pyarrow_dataset().count_rows())


def _newest_states_run(lake: Lake) -> str | None:
    """The newest states run that built rows of ``trajectory_states``: from the Delta log's
    per-file statistics (the dates' inventory), else from a scan of the column."""
    from curation.cluster.stage import inventory

    if not lake.has_table("trajectory_states"):
        return None
    runs = [r for joined, _ in inventory(lake, "trajectory_states").values() for r in joined.split(",") if r]
    return max(runs) if runs else None


def run_nightly(
    lake: Lake | str,
    *,
    date: dt.date | None = None,
    config: NightlyConfig | None = None,
    progress: ProgressFn | None = None,
    run_id: str | None = None,
) -> NightlySummary:
    """One night. ``date`` limits the drive-log partitions considered to that date (still only if it
    is new or was rewritten: rerunning a night that succeeded changes nothing)."""
    from curation.backends import check_backend
    from curation.cluster import DistanceWeights
    from curation.cluster.stage import run_cluster
    from curation.select import run_select
    from curation.states import run_states

    cfg = config or NightlyConfig()
    if isinstance(lake, Lake):
        lake = Lake(lake.root, {**cfg.storage, **lake.options}) if cfg.storage else lake
    else:
        lake = Lake(lake, cfg.storage)
    run_id = run_id or new_run_id()
    lake.require_drive_logs()
    started = dt.datetime.now(dt.UTC)
    t_all = time.perf_counter()
    summary = NightlySummary(run_id, str(lake.root), EXIT_OK)
    with run_context(run_id), LakeLock(lake, run_id, cfg.run.stale_lock_hours * 3600) as lock:
        if lock.took_over:
            summary.steps["stale_lock_taken_over"] = lock.took_over
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vacuum")
        vacuuming: Future[tuple[dict[str, int], dict[str, int], float]] | None = None
        try:
            t0 = time.perf_counter()
            st = run_states(lake, [date] if date else None, cfg.states,
                            progress=progress, run_id=run_id, force=False, backend=check_backend(cfg.run.backend))
            summary.timings["states_s"] = time.perf_counter() - t0
            log.info("states: %d partition(s), %d states in %.1f s", len(st.dates), st.counts.get("states", 0),
                     summary.timings["states_s"])
            summary.steps["states"] = {"dates": [d.isoformat() for d in st.dates], "states": st.counts.get("states", 0),
                                       "quarantined": st.counts.get("rows_quarantined", {}),
                                       "files_skipped": st.counts.get("files_skipped", {})}
            summary.steps["states"] |= {k: st.counts[k] for k in _KEPT_COUNTS if st.counts.get(k)}
            if st.warnings:
                summary.steps["states"]["warnings"] = st.warnings
            did = bool(st.dates)

            if lake.has_table("trajectory_states") and _state_count(lake) == 0:
                # every row so far was quarantined (or no log was long enough): nothing to cluster
                # or select; the night still ends with its counts
                log.warning("no trajectory-states in the lake yet: clustering and selection skipped "
                            "(quarantined: %s)", st.counts.get("rows_quarantined", {}))
                summary.steps["cluster"] = {"mode": "no_states", "clusters": 0, "new_states": 0, "exact_states": 0}
            elif lake.has_table("trajectory_states"):
                t0 = time.perf_counter()
                c = cfg.cluster
                with reuse_freed_memory():
                    cl = run_cluster(lake, tau=c.tau, weights=DistanceWeights(c.k_a, c.k_v, c.k_h),
                                     config=c.stream_config(), progress=progress, run_id=run_id,
                                     backend=cfg.run.backend)
                summary.timings["cluster_s"] = time.perf_counter() - t0
                log.info("cluster (%s): %s clusters in %.1f s", cl.mode, cl.counts.get("clusters"),
                         summary.timings["cluster_s"])
                summary.steps["cluster"] = {"mode": cl.mode, "clusters": cl.counts.get("clusters"),
                                            "new_states": cl.counts.get("new_states"),
                                            "exact": cl.counts.get("exact"),
                                            "resolution": cl.counts.get("resolution")}
                did |= cl.mode != "nothing_new"
                if did:      # the rewritten tables' replaced files go while the selection runs
                    vacuuming = pool.submit(_timed_vacuum, lake, cfg.run)

                failpoint("nightly.before_select")
                newest, last_sel = _newest_states_run(lake), _last_selection(lake)
                if cfg.select.budget > 0 and newest is not None and (last_sel is None or newest > last_sel):
                    t0 = time.perf_counter()
                    s = cfg.select
                    sel = run_select(lake, budget=s.budget, alpha=s.alpha, beta=s.beta, seed=s.seed, run_id=run_id)
                    summary.timings["select_s"] = time.perf_counter() - t0
                    log.info("select: %s states, manifest %s", sel.counts.get("selected"), sel.manifest_dir)
                    summary.steps["select"] = {"selected": sel.counts.get("selected"), "manifest": sel.manifest_dir}
                    did = True
            if vacuuming is None and did:
                vacuuming = pool.submit(_timed_vacuum, lake, cfg.run)
            if vacuuming is not None:
                _vacuumed(summary, vacuuming)
            summary.exit_code = EXIT_OK if did else EXIT_NOTHING_NEW
            status = "success" if did else "nothing_new"
            error = None
        except Exception as exc:
            status, error = "failed", f"{type(exc).__name__}: {exc}"
            _settle(vacuuming)
            pool.shutdown()
            summary.timings["total_s"] = time.perf_counter() - t_all
            _record(lake, summary, cfg, started, status, error)
            raise
        pool.shutdown()
        summary.timings["total_s"] = time.perf_counter() - t_all
        _record(lake, summary, cfg, started, status, error)
    return summary


#: the tables a night rewrites (whole, or now and then: the summary's rows at a compaction): each
#: rewrite leaves a full copy of them behind
REWRITTEN = ("micro_cluster_versions", "micro_novelty", "clusters")
#: the tables appended a row or a few at a time whose every reader aggregates or sorts (a compaction
#: keeps the rows, not necessarily their order), compacted once they hold ``run.compact_files``
#: files; nothing reads them while the selection runs, beside which this is done
COMPACTED = ("runs",)


def _settle(vacuuming: Future[tuple[dict[str, int], dict[str, int], float]] | None) -> None:
    """Wait for a vacuum still running when the night failed (under the lake's lock); its own
    failure is logged, the night's error is the one reported."""
    if vacuuming is None:
        return
    try:
        vacuuming.result()
    except Exception as exc:  # noqa: BLE001 — the night already failed for another reason
        log.warning("the vacuum of the rewritten tables failed too: %s", exc)


def _vacuumed(summary: NightlySummary, vacuuming: Future[tuple[dict[str, int], dict[str, int], float]]) -> None:
    """Wait for the night's vacuum (and compaction) and record what it did in ``summary``."""
    t0 = time.perf_counter()
    summary.steps["vacuum"], compacted, summary.timings["vacuum_s"] = vacuuming.result()
    if compacted:
        summary.steps["compacted"] = compacted
    summary.timings["vacuum_wait_s"] = time.perf_counter() - t0


def _timed_vacuum(lake: Lake, run: RunSection) -> tuple[dict[str, int], dict[str, int], float]:
    """(files vacuumed per table, files compacted per table, seconds): :func:`compact_small` then
    :func:`vacuum_rewritten`."""
    t0 = time.perf_counter()
    compacted = compact_small(lake, run.compact_files)
    return vacuum_rewritten(lake, run.keep_hours), compacted, time.perf_counter() - t0


def compact_small(lake: Lake, min_files: int) -> dict[str, int]:
    """Compact each of :data:`COMPACTED` that holds ``min_files`` files or more (:meth:`Lake.compact`);
    the files replaced per table compacted. A failure is logged: it only leaves the reads slower."""
    out = {}
    for name in COMPACTED:
        try:
            n = lake.compact(name, min_files)
        except Exception as exc:  # noqa: BLE001 — maintenance: the table is as it was
            log.warning("%s could not be compacted (%s): it is read file by file until it is", name, exc)
            continue
        if n:
            out[name] = n
    return out


def vacuum_rewritten(lake: Lake, keep_hours: int) -> dict[str, int]:
    """Delete the files of :data:`REWRITTEN` that rewrites replaced more than ``keep_hours`` ago
    (Delta vacuum): otherwise the lake's disk grows by a copy of the summary every night; and those
    of :data:`COMPACTED` that compactions replaced (listed only where there were some). Returns the
    files deleted per table."""
    out = {name: lake.vacuum(name, keep_hours) for name in REWRITTEN if lake.has_table(name)}
    for name in COMPACTED:
        n = lake.vacuum(name, keep_hours) if lake.has_table(name) else 0
        if n:
            out[name] = n
    return out


def _record(lake: Lake, s: NightlySummary, cfg: NightlyConfig, started: dt.datetime, status: str,
            error: str | None) -> None:
    try:
        record_run(lake, s.run_id, "nightly", status, started, params=cfg.to_dict(), counts=s.steps,
                   timings=s.timings, error=error)
    except Exception:  # noqa: BLE001 - the run record must not hide the run's own error
        log.exception("could not record the nightly run %s", s.run_id)
