"""Files are built in groups that share no log (parallel single-threaded pipelines)."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

from curation.lake import Lake
from curation.states import run_states
from curation.states.build import build_states
from curation.states.discover import DriveFile, discover, inspect_file, shard_files
from tests.conftest import kinematic_log, write_log


def f(name: str, lo: str | None, hi: str | None, rows: int = 10) -> DriveFile:
    return DriveFile(name, name, dt.date(2024, 1, 1), (), 1, 1, (), rows, lo, hi)


def test_overlapping_log_ranges_stay_together() -> None:
    files = [f("a", "log-a", "log-c", 100), f("b", "log-b", "log-b", 50), f("c", "log-d", "log-e", 70),
             f("d", "log-f", "log-f", 60)]
    groups = shard_files(files, 2)
    names = sorted(sorted(x.rel for x in g) for g in groups)
    assert names == [["a", "b"], ["c", "d"]]  # a and b overlap; the rest balances the rows


def test_no_statistics_means_one_group() -> None:
    files = [f("a", "x", "y"), f("b", None, None)]
    assert shard_files(files, 2) == [files]
    assert shard_files(files[:1], 4) == [files[:1]]


def test_log_split_over_files_gives_same_states_as_one_file(tmp_path: Path) -> None:
    t = np.arange(0, 120, 0.1)
    whole = kinematic_log("split", t, v0=9.0, yaw_rate=0.05)
    one, two = tmp_path / "one", tmp_path / "two"
    write_log(one, whole)
    half = len(t) // 2
    write_log(two, {k: v[:half] for k, v in whole.items()}, name="part-00000.parquet")
    write_log(two, {k: v[half:] for k, v in whole.items()}, name="part-00001.parquet")
    write_log(two, kinematic_log("other", t, v0=5.0), vehicle="v2")
    run_states(one)
    run_states(two)
    a = Lake(one).read("trajectory_states").sort_by("state_id")
    b = Lake(two).read("trajectory_states")
    b = b.filter(np.asarray(b.column("log_id").to_pylist()) == "split").sort_by("state_id")
    assert a.num_rows == b.num_rows > 0
    assert a.column("fut_xy").to_pylist() == b.column("fut_xy").to_pylist()


def test_sharded_build_equals_single_pipeline(sim_lake: Path) -> None:
    found = discover(sim_lake)
    files = [inspect_file(x) for fs in found.files.values() for x in fs]
    assert len(shard_files(files, 2)) == 2
    serial = build_states(files, threads=1)
    sharded = build_states(files, threads=2)
    assert sharded.counts["shards"] == 2 and "shards" not in serial.counts
    key = lambda r: r.states.sort_by("state_id")  # noqa: E731
    assert key(serial).equals(key(sharded))
    for k in ("rows_read", "states", "gaps", "buckets", "logs"):
        assert serial.counts[k] == sharded.counts[k], k
