"""Stage 1: drive logs → trajectory-states (SPEC §2), with bad input quarantined (SPEC §8).

``run_states`` is what ``curation states`` calls: it finds the partitions that are new or were
rewritten since they were last consumed (the watermark is the ``partitions`` column of ``runs``),
builds their states with DuckDB and replaces those dates in ``tables/trajectory_states`` in one
Delta commit.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.failpoints import failpoint
from curation.lake import Lake, new_run_id, record_run
from curation.progress import ProgressFn
from curation.states.build import BuildResult, build_states, logs_in
from curation.states.config import StatesConfig
from curation.states.discover import DriveFile, FileProblem, discover, fingerprint, inspect_file

__all__ = ["StatesConfig", "StatesSummary", "build_states", "consumed_partitions", "run_states", "states_warnings"]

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

    @property
    def warnings(self) -> list[str]:
        """One line per curated state kept or pruned because its input is gone, or label orphaned."""
        return states_warnings(self.counts)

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
    prune: bool = False,
) -> StatesSummary:
    """Build the states of new or rewritten partitions (or exactly ``dates``) and commit them.

    Rerunning a date replaces its states (and its quarantine records); it never duplicates them.
    With ``dates`` and ``force=False`` only those of ``dates`` that are new or rewritten are built.

    Curated states are never dropped because their input vanished: a state of a rebuilt date that
    the rebuild does not produce again (its file was removed, truncated, replaced or turned
    unreadable) is kept and counted (``states_kept_without_input``), and a date whose files are all
    gone keeps its states (``dates_without_input``). ``prune=True`` removes both instead
    (``states_pruned``, rebuilding the dates where earlier runs kept states) and counts the labels
    left pointing at no state (``labels_orphaned``).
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
        kept_before = _dates_with_kept_states(lake) if prune else set()
        todo = sorted(d for d, fp in fingerprints.items() if seen.get(d) != fp or d in kept_before)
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
    all_states, existing = _states_around(lake, todo, found.files, good)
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

    counts.update(_several_vehicles(result.states))
    scope = set(requested) if requested is not None else None
    keep = _vanished(all_states, todo, result.states, found.files, scope, prune)
    counts.update(keep.counts())

    summary = StatesSummary(run_id, str(lake.root), todo, skipped, counts, timings)
    if todo or keep.pruned_ids:
        t0 = time.perf_counter()
        summary.table_version = _commit(lake, run_id, todo, result, problems, keep)
        timings["commit_s"] = time.perf_counter() - t0
    if keep.pruned_ids:
        counts.update(_orphaned_labels(lake, keep.pruned_ids))
    for w in states_warnings(counts):
        log.warning("%s", w)
    timings["total_s"] = time.perf_counter() - t_start
    _record_run(lake, summary, config, started, fingerprints, {d: found.files[d] for d in todo})
    log.info("states run %s: %d dates, %d states", run_id, len(todo), counts.get("states", 0))
    return summary


def _commit(lake: Lake, run_id: str, todo: list[dt.date], result: BuildResult, problems: list[FileProblem],
            keep: Vanished) -> int:
    in_dates = _in_dates(todo)
    states = result.states
    if states.num_rows == 0:
        states = pa.table({"date": pa.array([], pa.date32())})
    states = states.append_column("states_run_id", pa.array([run_id] * states.num_rows, pa.string()))
    exists = lake.has_table("trajectory_states")
    version = lake.write(
        "trajectory_states",
        states,
        mode="overwrite" if exists else "append",
        predicate=keep.predicate(todo) if exists else None,
        description="trajectory-states (SPEC §2)",
    )
    failpoint("states.committed")
    if not todo:  # only states of dates without files were pruned
        return version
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


def _sql_text(value: str) -> str:
    return "'" + value.replace("'", "''") + "'"


def _in_dates(dates: Iterable[dt.date]) -> str:
    return "date IN (" + ", ".join(f"'{d.isoformat()}'" for d in dates) + ")"


@dataclass
class Vanished:
    """What a rebuild does with curated states whose input is gone (see :func:`run_states`)."""

    prune: bool
    kept_ids: dict[dt.date, list[str]] = field(default_factory=dict)  # kept, partly-vanished logs
    kept_logs: dict[dt.date, list[str]] = field(default_factory=dict)  # kept, wholly-vanished logs
    kept_by_date: dict[dt.date, int] = field(default_factory=dict)
    gone_dates: dict[dt.date, int] = field(default_factory=dict)  # dates without files: their states
    pruned_ids: list[str] = field(default_factory=list)

    def counts(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        kept = sum(self.kept_by_date.values())
        if kept:
            out["states_kept_without_input"] = kept
            out["states_kept_by_date"] = {d.isoformat(): n for d, n in sorted(self.kept_by_date.items())}
        if self.gone_dates and not self.prune:
            out["dates_without_input"] = {d.isoformat(): n for d, n in sorted(self.gone_dates.items())}
        if self.pruned_ids:
            out["states_pruned"] = len(self.pruned_ids)
        return out

    def predicate(self, todo: list[dt.date]) -> str:
        """The rows the commit replaces: the rebuilt dates but their kept states; with prune the
        dates without files too."""
        parts = []
        for d in todo:
            keep = []
            if self.kept_logs.get(d):
                keep.append("log_id IN (" + ", ".join(map(_sql_text, self.kept_logs[d])) + ")")
            if self.kept_ids.get(d):
                keep.append("state_id IN (" + ", ".join(map(_sql_text, self.kept_ids[d])) + ")")
            day = f"date = '{d.isoformat()}'"
            parts.append(f"({day} AND NOT ({' OR '.join(keep)}))" if keep else f"({day})")
        if self.prune and self.gone_dates:
            parts.append(_in_dates(self.gone_dates))
        return " OR ".join(parts) if parts else "false"


def states_warnings(counts: dict[str, Any]) -> list[str]:
    """The warning lines of a states run's counts: curated states kept or pruned because their input
    is gone, logs under several vehicles, labels left pointing at no state."""
    out = []
    if counts.get("states_kept_without_input"):
        out.append(f"{counts['states_kept_without_input']:,} curated states kept whose input files are gone "
                   "or no longer yield them (curation states --prune removes them)")
    if counts.get("dates_without_input"):
        n = sum(counts["dates_without_input"].values())
        out.append(f"{n:,} curated states kept in {len(counts['dates_without_input'])} date partition(s) whose "
                   "drive-log files are all gone (curation states --prune removes them)")
    if counts.get("states_pruned"):
        out.append(f"{counts['states_pruned']:,} states pruned: their input is gone")
    if counts.get("logs_under_several_vehicles"):
        out.append(f"{counts['logs_under_several_vehicles']:,} log(s) appear under more than one vehicle_id, e.g. "
                   f"{', '.join(counts['logs_under_several_vehicles_examples'])}: each state keeps its keyframe's vehicle")
    if counts.get("labels_orphaned"):
        out.append(f"{counts['labels_orphaned']:,} labels now point at no state, e.g. "
                   f"{', '.join(counts['labels_orphaned_examples'])}")
    return out


def _vanished(all_states: pa.Table, todo: list[dt.date], new_states: pa.Table,
              files: dict[dt.date, list[DriveFile]], scope: set[dt.date] | None, prune: bool) -> Vanished:
    """Which curated states the rebuild of ``todo`` would lose, and the dates whose files are gone
    (within ``scope``, the requested dates, or everywhere)."""
    out = Vanished(prune)
    if all_states.num_rows == 0:
        return out
    dates = all_states.column("date")
    gone = sorted(d for d in pc.unique(dates).to_pylist()
                  if d not in files and d not in todo and (scope is None or d in scope))
    if gone:
        g = all_states.filter(pc.is_in(dates, pa.array(gone, pa.date32())))
        out.gone_dates = dict(zip(*(c.to_pylist() for c in pc.value_counts(g.column("date")).flatten()),
                                  strict=True))
        if prune:
            out.pruned_ids += g.column("state_id").to_pylist()
    old = all_states.filter(pc.is_in(dates, pa.array(todo, pa.date32())))
    if old.num_rows == 0:
        return out
    new_ids = new_states.column("state_id") if new_states.num_rows else pa.array([], pa.string())
    again = pc.is_in(old.column("state_id"), new_ids)
    reproduced = {(d, lg) for d, lg in zip(*(old.filter(again).column(c).to_pylist() for c in ("date", "log_id")),
                                          strict=True)}
    lost = old.filter(pc.invert(again))
    by_date: dict[dt.date, dict[str, list[str]]] = {}
    for sid, day, log_id in zip(*(lost.column(c).to_pylist() for c in ("state_id", "date", "log_id")), strict=True):
        by_date.setdefault(day, {}).setdefault(log_id, []).append(sid)
    for day, logs in sorted(by_date.items()):
        if prune:
            out.pruned_ids += [sid for ids in logs.values() for sid in ids]
            continue
        out.kept_by_date[day] = sum(len(ids) for ids in logs.values())
        out.kept_logs[day] = sorted(lg for lg in logs if (day, lg) not in reproduced)
        out.kept_ids[day] = sorted(sid for lg, ids in logs.items() if (day, lg) in reproduced for sid in ids)
    return out


def _several_vehicles(states: pa.Table) -> dict[str, Any]:
    """Logs whose rows sit under more than one ``vehicle_id`` (folders or column): each state keeps
    the vehicle of its keyframe row, and the log is counted (a mislabelled upload, usually)."""
    if states.num_rows == 0 or "vehicle_id" not in states.column_names:
        return {}
    g = states.select(["log_id", "vehicle_id"]).group_by("log_id").aggregate([("vehicle_id", "count_distinct")])
    many = g.filter(pc.greater(g.column("vehicle_id_count_distinct"), 1)).column("log_id")
    if len(many) == 0:
        return {}
    return {"logs_under_several_vehicles": len(many), "logs_under_several_vehicles_examples": sorted(many.to_pylist())[:5]}


def _dates_with_kept_states(lake: Lake) -> set[dt.date]:
    """Dates where the latest states run that built them kept states whose input was gone."""
    runs = lake.read("runs", columns=["command", "status", "finished_at", "partitions", "counts"])
    latest: dict[dt.date, tuple[Any, bool]] = {}
    for row in runs.to_pylist():
        if row["command"] != "states" or row["status"] != "success":
            continue
        kept = json.loads(row["counts"] or "{}").get("states_kept_by_date", {})
        for p in row["partitions"] or []:
            prev = latest.get(p["date"])
            if prev is None or row["finished_at"] >= prev[0]:
                latest[p["date"]] = (row["finished_at"], bool(kept.get(p["date"].isoformat())))
    return {d for d, (_, k) in latest.items() if k}


def _states_around(lake: Lake, todo: list[dt.date], files: dict[dt.date, list[DriveFile]],
                   good: list[DriveFile]) -> tuple[pa.Table, pa.Table]:
    """What a run compares its new states with, read without the rest of the table:

    - the curated states (state_id, date, log_id) of the dates being built and of the dates whose
      files are gone (what :func:`_vanished` compares);
    - the states (state_id, date) outside the dates being built that may share an id with the
      files' states: a state id starts with its log id (``sql/states/trajectory_states.sql``), so
      those of the files' logs (every state outside the dates when those cannot be read)."""
    cols = ["state_id", "date", "log_id"]
    table = lake.delta("trajectory_states")
    if table is None:
        empty = lake.read("trajectory_states", columns=cols)
        return empty, empty.select(["state_id", "date"])
    present = {dt.date.fromisoformat(str(p["date"])) for p in table.partitions()}
    near = sorted(set(todo) | {d for d in present if d not in files})
    around = lake.read("trajectory_states", columns=cols, filters=pc.field("date").isin(pa.array(near, pa.date32())))
    outside = pc.invert(pc.field("date").isin(pa.array(todo, pa.date32())))
    logs = logs_in(good)
    if logs is None:
        return around, lake.read("trajectory_states", columns=["state_id", "date"], filters=outside)
    if len(logs) == 0:
        return around, around.slice(0, 0).select(["state_id", "date"])
    # the dates that hold the files' logs, from the log ids as the files hold them (one string per
    # distinct log and file, not per state; no state ids decoded)
    seen = lake.read("trajectory_states", columns=["log_id", "date"], filters=outside, dictionary=["log_id"])
    hit = _dates_of_logs(seen, logs)
    where = pc.field("date").isin(hit) & pc.field("log_id").isin(logs)
    return around, lake.read("trajectory_states", columns=["state_id", "date"], filters=where)


def _dates_of_logs(seen: pa.Table, logs: pa.Array) -> pa.Array:
    """The distinct dates of the rows of ``seen`` (log_id dictionary-encoded, date) whose log is one of ``logs``."""
    dates = []
    for ids, days in zip(seen.column("log_id").chunks, seen.column("date").chunks, strict=True):
        if not pa.types.is_dictionary(ids.type):
            dates.append(days.filter(pc.is_in(ids, value_set=logs)))
            continue
        known = np.asarray(pc.is_in(ids.dictionary, value_set=logs).to_numpy(zero_copy_only=False), bool)
        if known.any():
            rows = known[np.asarray(ids.indices.fill_null(0).to_numpy(zero_copy_only=False), np.int64)]
            dates.append(days.filter(pa.array(rows & np.asarray(ids.is_valid().to_numpy(zero_copy_only=False), bool))))
    return pc.unique(pa.chunked_array(dates, pa.date32())) if dates else pa.array([], pa.date32())


def _orphaned_labels(lake: Lake, removed: list[str]) -> dict[str, Any]:
    """Labels whose state was just removed."""
    if not lake.has_table("labels"):
        return {}
    ids = lake.read("labels", columns=["state_id"]).column("state_id")
    hit = pc.unique(ids.filter(pc.is_in(ids, pa.array(removed, pa.string()))))
    if len(hit) == 0:
        return {}
    return {"labels_orphaned": len(hit), "labels_orphaned_examples": sorted(hit.to_pylist())[:5]}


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
