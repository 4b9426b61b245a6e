"""Rerunning `states` never duplicates; only new or rewritten partitions are processed."""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.lake import Lake
from curation.states import consumed_partitions, run_states
from tests.conftest import kinematic_log, write_log


def content(lake: Path) -> pa.Table:
    t = Lake(lake).read("trajectory_states").drop_columns(["states_run_id"])
    return t.sort_by("state_id")


def copy_days(src: Path, dst: Path, days: list[str]) -> None:
    for d in days:
        shutil.copytree(src / "drive_logs" / f"date={d}", dst / "drive_logs" / f"date={d}")


def test_states_twice_gives_identical_tables(sim_lake: Path, tmp_path: Path) -> None:
    lake = tmp_path / "lake"
    copy_days(sim_lake, lake, ["2024-01-01", "2024-01-02"])
    first = run_states(lake)
    before = content(lake)
    v_before = Lake(lake).version("trajectory_states")
    again = run_states(lake)  # nothing new: no commit to the states table
    assert again.nothing_new and again.skipped_dates == first.dates
    assert Lake(lake).version("trajectory_states") == v_before
    forced = run_states(lake, dates=[dt.date(2024, 1, 1), dt.date(2024, 1, 2)])  # rebuild both
    assert forced.dates == first.dates
    after = content(lake)
    assert after.equals(before)
    ids = after.column("state_id").to_pylist()
    assert len(ids) == len(set(ids))
    q = Lake(lake).read("quarantine")
    assert q.num_rows == 0  # clean lake; a rebuild does not add quarantine rows either


def test_new_partition_processes_only_that_partition(sim_lake: Path, tmp_path: Path) -> None:
    lake = tmp_path / "lake"
    copy_days(sim_lake, lake, ["2024-01-01"])
    r1 = run_states(lake)
    assert r1.dates == [dt.date(2024, 1, 1)]
    day1 = Lake(lake).read("trajectory_states")
    copy_days(sim_lake, lake, ["2024-01-02"])
    r2 = run_states(lake)
    assert r2.dates == [dt.date(2024, 1, 2)] and r2.skipped_dates == [dt.date(2024, 1, 1)]
    t = Lake(lake).read("trajectory_states")
    old = t.filter(pc.equal(t.column("date"), pa.scalar(dt.date(2024, 1, 1))))
    # the first day's rows were not rewritten: same run id, same content
    assert set(old.column("states_run_id").to_pylist()) == {r1.run_id}
    assert old.sort_by("state_id").equals(day1.sort_by("state_id"))
    new = t.filter(pc.equal(t.column("date"), pa.scalar(dt.date(2024, 1, 2))))
    assert new.num_rows == r2.counts["states"] > 0
    assert set(new.column("states_run_id").to_pylist()) == {r2.run_id}
    runs = Lake(lake).read("runs").sort_by("started_at").to_pylist()
    assert [p["date"] for p in runs[-1]["partitions"]] == [dt.date(2024, 1, 2)]
    assert json.loads(runs[-1]["counts"])["rows_read"] == r2.counts["rows_read"]


def test_incremental_equals_full_build(sim_lake: Path, tmp_path: Path) -> None:
    inc, full = tmp_path / "inc", tmp_path / "full"
    copy_days(sim_lake, inc, ["2024-01-01"])
    run_states(inc)
    copy_days(sim_lake, inc, ["2024-01-02"])
    run_states(inc)
    copy_days(sim_lake, full, ["2024-01-01", "2024-01-02"])
    run_states(full)
    assert content(inc).equals(content(full))


def test_rewritten_partition_is_reprocessed(lake: Path) -> None:
    t = np.arange(0, 60, 0.1)
    write_log(lake, kinematic_log("a", t, v0=10.0))
    r1 = run_states(lake)
    n1 = r1.counts["states"]
    assert consumed_partitions(Lake(lake))[dt.date(2024, 1, 1)]
    # the logger rewrites the partition with a longer log
    path = write_log(lake, kinematic_log("a", np.arange(0, 90, 0.1), v0=10.0))
    os.utime(path, ns=(os.stat(path).st_atime_ns, os.stat(path).st_mtime_ns + 1_000_000))
    r2 = run_states(lake)
    assert r2.dates == [dt.date(2024, 1, 1)]
    assert r2.counts["states"] == n1 + 60
    assert Lake(lake).read("trajectory_states").num_rows == n1 + 60
