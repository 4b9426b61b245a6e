"""Argoverse 2 motion forecasting → drive logs: one log per (scenario, track).

Input: the scenario Parquet files of the published layout (``<split>/<scenario_id>/scenario_<scenario_id>.parquet``,
as ``av2.datasets.motion_forecasting.scenario_serialization`` writes them): one row per track and
timestep with ``observed``, ``track_id``, ``object_type``, ``object_category``, ``timestep``,
``position_x``, ``position_y``, ``heading``, ``velocity_x``, ``velocity_y``, and per scenario
``scenario_id``, ``start_timestamp``, ``end_timestamp``, ``num_timestamps``, ``focal_track_id``,
``city``. Timestamps are nanoseconds; the devkit's loader places timestep k at
``linspace(start_timestamp, end_timestamp, num_timestamps)[k]``, which is what this importer does
(10 Hz, 110 steps over 11 s in the published data). See ``docs/importers/argoverse2.md``.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import duckdb

from curation.lake import Lake
from curation.progress import ProgressFn
from curation.states.config import StatesConfig

from ._common import ImporterError, ImportSummary, safe_name
from ._stream import Query, StreamOptions, write_splits, write_tracks

__all__ = ["import_argoverse2", "FILE_PREFIX", "COLUMNS", "SPLIT_ROLES"]

FILE_PREFIX = "av2-"
COLUMNS = ("track_id", "object_type", "timestep", "position_x", "position_y", "heading", "velocity_x",
           "velocity_y", "scenario_id", "start_timestamp", "end_timestamp", "num_timestamps", "focal_track_id",
           "city")
#: the folder a scenario sits in (train / val / test) → its role in the experiment; test scenarios
#: have 5 s of observed history only (no states), so no role
SPLIT_ROLES = {"train": "train", "val": "test"}
FILES_PER_QUERY = 512


def _scenario_files(paths: Sequence[str | os.PathLike[str]]) -> list[Path]:
    out: list[Path] = []
    for p in (Path(x).expanduser().resolve() for x in paths):
        if p.is_dir():
            out += sorted(q for q in p.rglob("scenario_*.parquet") if not q.name.startswith("."))
        elif p.is_file():
            out.append(p)
        else:
            raise ImporterError(f"no Argoverse 2 scenario file or folder {p}", path=p)
    if not out:
        raise ImporterError(f"no scenario_*.parquet files under {[str(p) for p in paths]}")
    return sorted(set(out))


def _split_of(path: Path) -> str | None:
    """``train`` / ``val`` / ``test`` from the published layout ``<split>/<id>/scenario_<id>.parquet``."""
    for part in (path.parent.parent.name, path.parent.name):
        if part in ("train", "val", "test"):
            return part
    return None


def _check_clock(files: Sequence[Path]) -> None:
    """Without ``date`` the scenarios' own clocks are used: they must be UTC epoch nanoseconds in the
    states stage's plausible range."""
    lo, hi = StatesConfig().ts_min_us * 1000, StatesConfig().ts_max_us * 1000
    con = duckdb.connect(":memory:")
    try:
        row = con.execute("SELECT min(start_timestamp), max(end_timestamp) FROM read_parquet(?, union_by_name = true)",
                          [[str(f) for f in files]]).fetchone()
    except duckdb.Error as exc:
        raise ImporterError(f"cannot read the scenarios' start_timestamp: {str(exc).splitlines()[0]}") from exc
    finally:
        con.close()
    if row is None or row[0] is None:
        return
    first, last = int(row[0]), int(row[1] if row[1] is not None else row[0])
    if first < lo or last >= hi:
        raise ImporterError(f"the scenarios' start_timestamp {first} ns is not a UTC epoch time between 2000 and 2100: "
                            "give --date YYYY-MM-DD to place each scenario's clock on that day", path=files[0])


def import_argoverse2(
    paths: Sequence[str | os.PathLike[str]],
    lake: str | os.PathLike[str] | Lake,
    *,
    object_types: Sequence[str] | None = None,
    date: dt.date | None = None,
    name: str | None = None,
    progress: ProgressFn | None = None,
) -> ImportSummary:
    """Import Argoverse 2 scenarios (files, or folders searched for ``scenario_*.parquet``).

    log_id ``<scenario_id>/<track_id>``; x, y = position (m, city frame); yaw = heading (rad);
    speed = |velocity| (m/s); timestamp_us = the devkit's timestep time (ns → µs, rounded), or, with
    ``date``, ``date`` midnight UTC + timestep × the scenario's step (relative clocks on one day).
    Every row is kept whatever its ``observed`` flag (in train / val it marks the 5-s history
    window; the future rows are recorded ground truth too). Extra columns ``object_type``, ``object_category``, ``city``, ``focal`` (the scenario's
    focal track). object_types: keep only these (e.g. ``["vehicle", "bus"]``; default all).
    The train/val/test folder is written to ``<lake>/splits/`` (train → train, val → test).
    """
    files = _scenario_files(paths)
    con = duckdb.connect(":memory:")
    summary = ImportSummary(source="argoverse2", lake="")
    problems: list[dict[str, Any]] = []
    good: list[Path] = []
    try:
        for f in files:
            try:
                cols = {str(r[0]) for r in con.execute("DESCRIBE SELECT * FROM read_parquet(?)", [str(f)]).fetchall()}
            except duckdb.Error as exc:
                msg = str(exc).splitlines()[0]
                summary.skip("unreadable_file", f"{f}: {msg}")
                problems.append({"source_file": str(f), "reason": "unreadable_file", "detail": msg[:500]})
                continue
            missing = [c for c in COLUMNS if c not in cols]
            if missing:
                summary.skip("missing_columns", f"{f}: lacks {missing}")
                problems.append({"source_file": str(f), "reason": "missing_columns", "detail": f"lacks {missing}"})
                continue
            good.append(f)
    finally:
        con.close()
    if not good:
        raise ImporterError(f"none of the {len(files)} scenario file(s) can be imported "
                            f"({'; '.join(v[0] for v in summary.skipped_examples.values())})", path=files[0])
    if date is None:
        _check_clock(good)
    step = ("CASE WHEN num_timestamps > 1 THEN CAST(end_timestamp - start_timestamp AS DOUBLE) / (num_timestamps - 1)"
            " ELSE 0 END")
    if date is None:
        t_us = f"CAST(round((start_timestamp + timestep * {step}) / 1000.0) AS BIGINT)"
    else:
        base = int(dt.datetime(date.year, date.month, date.day, tzinfo=dt.UTC).timestamp() * 1_000_000)
        t_us = f"{base} + CAST(round(timestep * {step} / 1000.0) AS BIGINT)"
    where = "" if not object_types else " WHERE list_contains(?::VARCHAR[], CAST(object_type AS VARCHAR))"
    queries = []
    for i in range(0, len(good), FILES_PER_QUERY):
        chunk = good[i:i + FILES_PER_QUERY]
        sql = (
            "SELECT CAST(scenario_id AS VARCHAR) || '/' || CAST(track_id AS VARCHAR) AS log_id,"
            f" {t_us} AS timestamp_us, TRY_CAST(position_x AS DOUBLE) AS x, TRY_CAST(position_y AS DOUBLE) AS y,"
            " TRY_CAST(heading AS DOUBLE) AS yaw,"
            " sqrt(TRY_CAST(velocity_x AS DOUBLE) ^ 2 + TRY_CAST(velocity_y AS DOUBLE) ^ 2) AS speed,"
            " CAST(object_type AS VARCHAR) AS object_type,"
            " TRY_CAST(object_category AS INTEGER) AS object_category, CAST(city AS VARCHAR) AS city,"
            " CAST(track_id AS VARCHAR) = CAST(focal_track_id AS VARCHAR) AS focal, filename AS _src"
            " FROM read_parquet(?, filename = true, union_by_name = true)" + where
        )
        params: list[Any] = [[str(f) for f in chunk]] + ([list(object_types)] if object_types else [])
        queries.append(Query(sql, params, label=str(chunk[0]), size_bytes=sum(f.stat().st_size for f in chunk)))
    split_by_scenario: dict[str, str] = {}
    for f in good:
        s = _split_of(f)
        if s is not None:
            split_by_scenario[f.name.removeprefix("scenario_").removesuffix(".parquet")] = s
    logs: dict[str, str] = {}

    def collect(t: Any) -> Any:
        for lid in set(t.column("log_id").to_pylist()):
            if lid is not None:
                logs.setdefault(lid, lid.split("/")[0])
        return t

    def after(store: Lake, s: ImportSummary) -> None:
        if not split_by_scenario:
            return
        ids = sorted(logs)
        path = write_splits(store, f"{FILE_PREFIX}{safe_name(name_)}", ids,
                            [split_by_scenario.get(logs[i]) for i in ids], SPLIT_ROLES, "argoverse2")
        s.notes["splits"] = {"file": path, "scenarios_by_split": {
            k: sum(1 for v in split_by_scenario.values() if v == k) for k in sorted(set(split_by_scenario.values()))}}

    name_ = name or (safe_name(files[0].parent.parent.name) if _split_of(files[0]) else safe_name(files[0].stem))
    notes = {"clock": "start_timestamp (ns) + timestep × (end − start)/(num_timestamps − 1)" if date is None
             else f"relative: {date.isoformat()} + timestep × step", "object_types": list(object_types or [])}
    opts = StreamOptions(name=name_, prefix=FILE_PREFIX, bucket_bytes=16 << 20)
    return write_tracks(lake, queries, opts, source="argoverse2", summary=summary, file_problems=problems,
                        params={"paths": [str(p) for p in paths], "files": len(files), "date": date.isoformat()
                                if date else None, "object_types": list(object_types or [])},
                        notes=notes, batch_fn=collect, after_write=after, progress=progress)
