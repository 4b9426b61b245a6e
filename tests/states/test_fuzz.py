"""Property-based fuzzing of the states stage (SPEC §8): generated hostile drive-log files next to
one good log, and the invariants every run must keep.

Each example writes a lake with the good log and one to three generated files (schema drift,
hostile strings, extreme and sentinel numbers, odd partition paths, symlinked folders, duplicate and
colliding column names), runs the states stage and checks: it completes; the good log's states are
exactly those of a lake holding the good log alone; every row of every file is read or set aside
with its file (counted); no more rows are quarantined than were read; every quarantine record has a
known reason; every state is finite and within the plausibility bounds; no state id repeats.

The bounded profile (``ci``, deterministic) runs with the suite; ``test_states_fuzz_long`` (marked
slow) runs the long one: ``pytest -m slow tests/states/test_fuzz.py``, or any test under
``HYPOTHESIS_PROFILE=long``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings
from hypothesis import strategies as st

from curation.lake import Lake
from curation.states import run_states
from tests.states.test_bad_input import T0, put, straight
from tests.states.test_hostile import CHECKED, _assert_plausible, _parquet_rows

GOOD = "drive_logs/date=2024-01-01/vehicle_id=v1/good.parquet"
REASONS = {
    # rows
    "missing_log_id", "missing_timestamp", "missing_pose", "non_finite_pose", "pose_out_of_range",
    "timestamp_out_of_range", "duplicate_timestamp", "position_jump", "state_in_other_partition",
    "implausible_state",
    # files
    "corrupt_file", "empty_file", "missing_columns", "mistyped_columns", "not_parquet", "bad_partition",
    "no_date_partition", "ambiguous_partition", "linked_twice", "unreadable_file", "undecodable_path",
    "duplicate_columns",
}
SENTINELS = [float("nan"), float("inf"), float("-inf"), float(np.finfo(np.float32).max), -1e300, 1e-310, -0.0,
             0.0, 1e9]
HOSTILE_NAMES = ["file_row_number", "file_index", "filename", "file_rank", "extra", "date", "vehicle_id", "X",
                 "Log_Id", "", " ", "a\x00b", "__curation_x_0", "state_id", "ü", "x_1", "speed"]
PATHS = ["date=2024-01-01/vehicle_id=v2", "date=2024-01-01", "date=2024-01-02/vehicle_id=v1",
         "date=2024-01-01/date=2024-01-07", "vehicle_id=v1", "date=2024-13-45/vehicle_id=v1",
         "date=2024-01-01/region=eu/vehicle_id=v3", "date=2024-01-01/vehicle_id=", "link:date=2024-01-03",
         "link:date=2024-01-01/vehicle_id=v5", "bytes:date=2024-01-01/vehicle_id=v\xff"]

_CLEAN: dict[str, dict] = {}


def _states(root: Path) -> dict[str, dict]:
    return {r["state_id"]: r for r in Lake(root).read("trajectory_states").to_pylist()}


def _good() -> pa.Table:
    return straight("good", 30, yaw=0.7, start=T0, x0=-800.0)


def clean_states() -> dict[str, dict]:
    if not _CLEAN:
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp) / "lake"
            put(root, GOOD, _good())
            run_states(root)
            _CLEAN.update(_states(root))
    return _CLEAN


@st.composite
def hostile_file(draw: st.DrawFn) -> dict[str, Any]:
    n = draw(st.integers(0, 160))
    start = draw(st.sampled_from([T0 + 3_000_000, T0 * 1000, T0 // 1000, -T0, 0, 2**62]))
    step = draw(st.sampled_from([100_000, 100_000, 1, 3_000_000, 0]))
    ts: Any = start + np.arange(n, dtype=np.int64) * step
    ts_type = draw(st.sampled_from(["int64", "int64", "int32", "float64", "string"]))
    if ts_type == "int32":
        ts = pa.array(ts, pa.int64()).cast(pa.int32(), safe=False)
    elif ts_type == "float64":
        ts = pa.array(ts.astype(np.float64))
    elif ts_type == "string":
        ts = pa.array([str(v) for v in ts])
    else:
        ts = pa.array(ts, pa.int64())
    log_id = "h-" + draw(st.text(st.characters(exclude_categories=("Cs",)), max_size=10))
    ids = pa.array([log_id] * n) if not draw(st.booleans()) or n == 0 else pa.array(
        [None if draw(st.booleans()) else log_id for _ in range(n)], pa.string())
    s = np.arange(n) * 1.0
    cols: dict[str, Any] = {"log_id": ids, "timestamp_us": ts,
                            "x": 500.0 + s, "y": 900.0 + 0.0 * s, "yaw": np.full(n, 0.1)}
    for c in ("x", "y", "yaw", "speed", "accel", "yaw_rate"):
        if c in ("speed", "accel", "yaw_rate"):
            if not draw(st.booleans()):
                continue
            cols[c] = np.full(n, 1.0)
        if n and draw(st.booleans()):
            vals = np.array(cols[c], dtype=np.float64)
            k = draw(st.integers(1, n))
            where = draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=k))
            vals[where] = draw(st.sampled_from(SENTINELS))
            cols[c] = vals
    if draw(st.booleans()):
        cols.pop(draw(st.sampled_from(["log_id", "timestamp_us", "x", "y", "yaw"])))
    names = list(cols)
    arrays = [pa.array(v) if not isinstance(v, pa.Array) else v for v in cols.values()]
    for extra in draw(st.lists(st.sampled_from(HOSTILE_NAMES), max_size=3)):
        names.append(extra)
        arrays.append(pa.array([draw(st.sampled_from(["v", "", "\u202e"]))] * n))
    if draw(st.booleans()) and names:  # a column twice (same name)
        i = draw(st.integers(0, len(names) - 1))
        names.append(names[i])
        arrays.append(arrays[i])
    return {"table": pa.Table.from_arrays(arrays, names=names), "path": draw(st.sampled_from(PATHS)),
            "row_group": draw(st.sampled_from([None, 7]))}


def _write(root: Path, i: int, spec: dict[str, Any]) -> None:
    path: str = spec["path"]
    rel_dir = f"drive_logs/{path}"
    if path.startswith("link:"):  # a folder outside the lake, linked in
        real = root.parent / f"outside-{i}" / "vehicle_id=v8"
        rel_dir = f"drive_logs/{path[5:]}"
        link = root / rel_dir
        link.parent.mkdir(parents=True, exist_ok=True)
        real.mkdir(parents=True)
        if not link.exists():
            link.symlink_to(real.parent, target_is_directory=True)
        target = real / f"h{i}.parquet"
    elif path.startswith("bytes:"):  # a folder named in another encoding
        folder = os.fsencode(str(root / "drive_logs")) + b"/" + path[6:].encode("latin-1")
        os.makedirs(folder, exist_ok=True)
        with open(folder + f"/h{i}.parquet".encode(), "wb") as fh:
            pq.write_table(spec["table"], fh, row_group_size=spec["row_group"])
        return
    else:
        target = root / rel_dir / f"h{i}.parquet"
    target.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(spec["table"], target, row_group_size=spec["row_group"])


def check_invariants(specs: list[dict[str, Any]]) -> None:
    clean = clean_states()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "lake"
        put(root, GOOD, _good())
        for i, spec in enumerate(specs):
            _write(root, i, spec)
        s = run_states(root)  # completes: never raises on bad input
        states = _states(root)
        counts = s.counts
        good = {k: v for k, v in states.items() if v["log_id"] == "good"}
        assert set(good) == set(clean)
        for k, w in clean.items():
            for c in CHECKED:
                assert np.allclose(np.asarray(good[k][c], float), np.asarray(w[c], float), atol=1e-6), (k, c)
        assert counts["rows_read"] + counts["rows_in_skipped_files"] == _parquet_rows(root)
        assert sum(counts["rows_quarantined"].values()) <= counts["rows_read"]
        q = Lake(root).read("quarantine").to_pylist()
        assert {r["reason"] for r in q} <= REASONS, {r["reason"] for r in q} - REASONS
        assert all(r["rows"] >= 0 for r in q)
        ids = Lake(root).read("trajectory_states", columns=["state_id"]).column("state_id").to_pylist()
        assert len(ids) == len(set(ids))
        _assert_plausible(states)
        assert os.path.isdir(root / "tables" / "runs")


@given(st.lists(hostile_file(), min_size=1, max_size=3))
def test_states_fuzz(specs: list[dict[str, Any]]) -> None:
    check_invariants(specs)


@pytest.mark.slow
@settings(max_examples=400, derandomize=False)
@given(st.lists(hostile_file(), min_size=1, max_size=3))
def test_states_fuzz_long(specs: list[dict[str, Any]]) -> None:
    check_invariants(specs)
