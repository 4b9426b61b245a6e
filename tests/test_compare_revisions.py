"""benchmarks/compare_revisions.py: the comparison finds every kind of difference and nothing else."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pyarrow as pa
import pytest

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "compare_revisions.py"


@pytest.fixture(scope="module")
def cr():
    sys.path.insert(0, str(_PATH.parent))
    try:
        spec = importlib.util.spec_from_file_location("compare_revisions", _PATH)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.path.remove(str(_PATH.parent))


def _states() -> pa.Table:
    return pa.table({
        "state_id": ["s1", "s2", "s3"],
        "x": [0.0, float("nan"), None],
        "fut_xy": [[[1.0, 2.0]], [[3.0, 4.0]], None],
        "kinematics_source": ["log", "derived", None],
    })


def _with(t: pa.Table, column: str, values: list) -> pa.Table:
    return t.set_column(t.column_names.index(column), column, pa.array(values, t.schema.field(column).type))


def test_equal_tables_with_nan_and_nulls_are_identical(cr):
    assert cr.compare_tables(_states(), _states(), "trajectory_states") == []


@pytest.mark.parametrize(("column", "values", "expect"), [
    ("x", [1e-15, float("nan"), None], "max abs difference 1e-15"),
    ("x", [-0.0, float("nan"), None], "max abs difference 0"),  # bit for bit: -0.0 is not 0.0
    ("x", [0.0, float("nan"), 0.0], "state_id='s3': None -> 0.0"),
    ("fut_xy", [[[1.0, 2.0]], [[3.0, 4.5]], None], "max abs difference 0.5"),
    ("fut_xy", [[[1.0, 2.0]], [[3.0, 4.0, 5.0]], None], "state_id='s2'"),
    ("kinematics_source", ["log", "mixed", None], "'derived' -> 'mixed'"),
])
def test_one_changed_value_is_reported(cr, column, values, expect):
    diffs = cr.compare_tables(_states(), _with(_states(), column, values), "trajectory_states")
    assert len(diffs) == 1 and diffs[0].startswith(f"trajectory_states.{column}: 1 of 3 rows differ")
    assert expect in diffs[0]


def test_schema_and_row_count_differences(cr):
    t = _states()
    other = t.set_column(1, "x", pa.array([1, 2, 3]))
    assert cr.compare_tables(t, other, "t") == ["t: schema differs in x (double -> int64)"]
    assert cr.compare_tables(t, t.slice(0, 2), "t") == ["t: 3 rows before, 2 after"]


def test_prepare_drops_timings_renames_runs_and_the_lake(cr, tmp_path):
    names = cr.Names(tmp_path / "lake", ["20240101T000000.000002Z-bbbb", "20240101T000000.000001Z-aaaa"])
    t = pa.table({
        "run_id": ["20240101T000000.000002Z-bbbb", "20240101T000000.000001Z-aaaa"],
        "command": ["select", "states"],
        "started_at": pa.array([1, 2], pa.timestamp("us", tz="UTC")),
        "params": [f'{{"manifest": "{tmp_path}/lake/manifests/20240101T000000.000002Z-bbbb", "read_s": 1.5}}', "{}"],
        "counts": ['{"states": 3, "segment_seconds": 2.5, "timings": {"a_s": 1}}', None],
    })
    out = cr.prepare(t, "runs", names).to_pylist()
    assert out == [
        {"command": "states", "counts": None, "params": "{}", "run_id": "{run 0}"},
        {"command": "select", "counts": '{"segment_seconds": 2.5, "states": 3}',
         "params": '{"manifest": "{lake}/manifests/{run 1}"}', "run_id": "{run 1}"},
    ]


def test_manifest_files_compare_parsed_and_renamed(cr, tmp_path):
    def lake(name: str, run_id: str, selected: int) -> tuple:
        root = tmp_path / name
        folder = root / "manifests" / run_id
        folder.mkdir(parents=True)
        (folder / "summary.json").write_text(
            f'{{"run_id": "{run_id}", "lake": "{root}", "selected": {selected}, "timings": {{"read_s": 0.{selected}}}}}')
        (folder / "manifest.jsonl").write_text('{"rank": 0}\n{"rank": 1}\n')
        (folder / "notes.txt").write_text(f"written to {root}\n")
        return root, cr.Names(root, [run_id])

    (a, na), (b, nb) = lake("a", "20240101T000000.000001Z-aaaa", 5), lake("b", "20240102T000000.000001Z-bbbb", 5)
    diffs, rows = cr.compare_manifests(a, b, na, nb)
    assert diffs == [] and set(rows) == {f"manifests/{{run 0}}/{f}" for f in ("summary.json", "manifest.jsonl", "notes.txt")}
    (c, nc) = lake("c", "20240103T000000.000001Z-cccc", 6)
    diffs, _ = cr.compare_manifests(a, c, na, nc)
    assert len(diffs) == 1 and diffs[0].startswith("manifests/{run 0}/summary.json: 1 / 1 records")
    assert "'selected': 5" in diffs[0] and "'selected': 6" in diffs[0]
