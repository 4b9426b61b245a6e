"""Stage 1: drive logs → trajectory-states (SPEC §2), with bad input quarantined (SPEC §8).

``run_states`` is what ``curation states`` calls: it finds the partitions that are new or were
rewritten since they were last consumed (the watermark is the ``partitions`` column of ``runs``),
builds their states with DuckDB and replaces those dates in ``tables/trajectory_states`` in one
Delta commit.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from curation.failpoints import failpoint
from curation.lake import Lake, new_run_id, record_run
from curation.progress import ProgressFn
from curation.states.build import BuildResult, build_states
from curation.states.config import StatesConfig
from curation.states.discover import DriveFile, FileProblem, discover, fingerprint, inspect_file

__all__ = ["StatesConfig", "StatesSummary", "build_states", "consumed_partitions", "run_states"]

log = logging.getLogger(__name__)


@dataclass
class StatesSummary:
    """The outcome of one ``states`` run (also the row written to ``runs``)."""

    run_id: str
    lake: str
    dates: list[dt.date]
    skipped_dates: list[dt.date]
    counts: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    table_version: int | None = None

    @property
    def nothing_new(self) -> bool:
        return not self.dates

    def to_dict(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "lake": self.lake,
            "dates": [d.isoformat() for d in self.dates],
            "skipped_dates": [d.isoformat() for d in self.skipped_dates],
            "counts": self.counts,
            "timings": {k: round(v, 4) for k, v in self.timings.items()},
            "table_version": self.table_version,
        }


def consumed_partitions(lake: Lake) -> dict[dt.date, str]:
    """The fingerprint of each date partition as last consumed by a successful ``states`` run."""
    runs = lake.read("runs", columns=["command", "status", "finished_at", "partitions"])
    out: dict[dt.date, tuple[Any, str]] = {}
    for row in runs.to_pylist():
        if row["command"] != "states" or row["status"] != "success":
            continue
        for p in row["partitions"] or []:
            prev = out.get(p["date"])
            if prev is None or row["finished_at"] >= prev[0]:
                out[p["date"]] = (row["finished_at"], p["fingerprint"])
    return {d: fp for d, (_, fp) in out.items()}


def run_states(
    lake: Lake | str,
    dates: Iterable[dt.date] | None = None,
    config: StatesConfig | None = None,
    *,
    threads: int | None = None,
    progress: ProgressFn | None = None,
    run_id: str | None = None,
    force: bool = True,
    backend: str = "local",
) -> StatesSummary:
    """Build the states of new or rewritten partitions (or exactly ``dates``) and commit them.

    Rerunning a date replaces its states (and its quarantine records); it never duplicates them.
    With ``dates`` and ``force=False`` only those of ``dates`` that are new or rewritten are built.
    """
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    lake.require_drive_logs()
    config = config or StatesConfig()
    run_id = run_id or new_run_id()
    started = dt.datetime.now(dt.UTC)
    t_start = time.perf_counter()
    requested = sorted(set(dates)) if dates is not None else None

    lake.make_default()  # footers and DuckDB scans see file URLs only: they use this lake's filesystem
    found = discover(lake, requested)
    fingerprints = {d: fingerprint(fs) for d, fs in found.files.items()}
    if requested is not None and force:
        todo = [d for d in requested if d in found.files]
        missing = [d for d in requested if d not in found.files]
        skipped: list[dt.date] = []
    else:
        seen = consumed_partitions(lake)
        todo = sorted(d for d, fp in fingerprints.items() if seen.get(d) != fp)
        skipped = sorted(d for d in fingerprints if d not in todo)
        missing = [d for d in requested if d not in found.files] if requested is not None else []

    problems: list[FileProblem] = list(found.problems)
    good: list[DriveFile] = []
    candidates = [f for d in todo for f in found.files[d]]
    checked_files: Iterator[DriveFile | FileProblem]
    if lake.local:
        checked_files = map(inspect_file, candidates)
    else:  # footers on an object store: one round trip each, so several at a time (order kept)
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(16) as pool:
            checked_files = iter(list(pool.map(inspect_file, candidates)))
    for checked in checked_files:
        (problems if isinstance(checked, FileProblem) else good).append(checked)  # type: ignore[arg-type]

    # states outside the dates being built (empty on a first run: the check still runs, so a log
    # copied under two dates of this run is caught too)
    existing = lake.read("trajectory_states", columns=["state_id", "date"])
    existing = existing.filter(pc.invert(pc.is_in(existing.column("date"), pa.array(todo, pa.date32()))))
    result = build_states(
        good, config, lake_root=lake.root, existing_states=existing, threads=threads, progress=progress,
        backend=backend,
    )
    problems += result.file_problems

    counts = dict(result.counts)
    counts["dates"] = len(todo)
    counts["files_skipped"] = _count(p.reason for p in problems)
    counts["rows_in_skipped_files"] = sum(p.rows for p in problems)
    counts["files_ignored"] = found.ignored
    if missing:
        counts["dates_without_files"] = [d.isoformat() for d in missing]
    timings = dict(result.timings)

    summary = StatesSummary(run_id, str(lake.root), todo, skipped, counts, timings)
    if todo:
        t0 = time.perf_counter()
        summary.table_version = _commit(lake, run_id, todo, result, problems)
        timings["commit_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start
    _record_run(lake, summary, config, started, fingerprints, {d: found.files[d] for d in todo})
    log.info("states run %s: %d dates, %d states", run_id, len(todo), counts.get("states", 0))
    return summary


def _commit(lake: Lake, run_id: str, todo: list[dt.date], result: BuildResult, problems: list[FileProblem]) -> int:
    in_dates = "date IN (" + ", ".join(f"'{d.isoformat()}'" for d in todo) + ")"
    states = result.states
    if states.num_rows == 0:
        states = pa.table({"date": pa.array([], pa.date32())})
    states = states.append_column("states_run_id", pa.array([run_id] * states.num_rows, pa.string()))
    exists = lake.has_table("trajectory_states")
    version = lake.write(
        "trajectory_states",
        states,
        mode="overwrite" if exists else "append",
        predicate=in_dates if exists else None,
        description="trajectory-states (SPEC §2)",
    )
    failpoint("states.committed")
    q = result.quarantine
    file_rows = pa.table(
        {
            "date": pa.array([p.date for p in problems], pa.date32()),
            "source_file": pa.array([p.rel for p in problems], pa.string()),
            "log_id": pa.nulls(len(problems), pa.string()),
            "timestamp_us": pa.nulls(len(problems), pa.int64()),
            "reason": pa.array([p.reason for p in problems], pa.string()),
            "detail": pa.array([p.detail for p in problems], pa.string()),
            "rows": pa.array([p.rows for p in problems], pa.int64()),
        }
    )
    q = pa.concat_tables([q.cast(file_rows.schema), file_rows])
    q = q.append_column("run_id", pa.array([run_id] * q.num_rows, pa.string()))
    q = q.append_column("stage", pa.array(["states"] * q.num_rows, pa.string()))
    exists = lake.has_table("quarantine")
    lake.write(
        "quarantine",
        q,
        mode="overwrite" if exists else "append",
        predicate=f"stage = 'states' AND ({in_dates} OR date IS NULL)" if exists else None,
    )
    return version


def _record_run(
    lake: Lake,
    summary: StatesSummary,
    config: StatesConfig,
    started: dt.datetime,
    fingerprints: dict[dt.date, str],
    files: dict[dt.date, list[DriveFile]],
) -> None:
    parts = [{"date": d, "fingerprint": fingerprints[d], "files": len(files[d])} for d in summary.dates]
    record_run(lake, summary.run_id, "states", "success", started, params=config.to_dict(), counts=summary.counts,
               timings=summary.timings, partitions=parts)


def _count(items: Iterable[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for it in items:
        out[it] = out.get(it, 0) + 1
    return dict(sorted(out.items()))
