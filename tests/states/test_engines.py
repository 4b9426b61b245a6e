"""The default state builder (DuckDB scan + numba passes) against the SQL reference (``sql/states/``).

Both engines must give the same states (ids, strings and dates exactly, numbers to 1e-9), the same
quarantine records and the same counts: on the simulated fleet, on every case of the bad-input
matrix, and on inputs aimed at the passes that replaced SQL (interleaved and split logs, a log
running across a date boundary, duplicates resolved by file name whatever the file order, several
grid points per interval, extra columns of many types, random defects).
"""

from __future__ import annotations

import datetime as dt
import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest

from curation.errors import ConfigError
from curation.states import StatesConfig
from curation.states.build import BuildResult, build_states, connect, register_drive_rows
from curation.states.discover import DriveFile, discover, inspect_file
from tests.states.test_bad_input import CASES, T0, US, put, straight

NO_STATES = pa.table({"state_id": pa.array([], pa.string()), "date": pa.array([], pa.date32())})
Q_KEY = ["reason", "source_file", "log_id", "timestamp_us", "detail", "date"]


def lake_files(root: Path) -> list[DriveFile]:
    found = discover(root)
    return [f for f in (inspect_file(f) for fs in found.files.values() for f in fs) if isinstance(f, DriveFile)]


def build_both(root: Path, files: list[DriveFile] | None = None, *, threads: int = 1,
               config: StatesConfig | None = None) -> tuple[BuildResult, BuildResult]:
    files = lake_files(root) if files is None else files
    kw = dict(config=config, lake_root=root, existing_states=NO_STATES, threads=threads)
    return build_states(files, engine="sql", **kw), build_states(files, **kw)


def assert_same(ref: BuildResult, got: BuildResult, tol: float = 1e-9) -> None:
    a, b = ref.states, got.states
    assert a.num_rows == b.num_rows
    assert a.schema.equals(b.schema), (a.schema, b.schema)
    if a.num_rows:
        assert_same_states(a, b, tol)
    qa, qb = (r.quarantine.sort_by([(k, "ascending") for k in Q_KEY]) for r in (ref, got))
    assert qa.equals(qb), (qa.to_pylist()[:5], qb.to_pylist()[:5])
    assert ref.counts == got.counts
    assert [p.rel for p in ref.file_problems] == [p.rel for p in got.file_problems]


def assert_same_states(a: pa.Table, b: pa.Table, tol: float) -> None:
    a, b = a.sort_by("state_id"), b.sort_by("state_id")
    for name in a.column_names:
        ca, cb = a.column(name), b.column(name)
        if pa.types.is_floating(ca.type):
            diff = np.abs(ca.to_numpy() - cb.to_numpy())
            assert diff.max() <= tol, (name, diff.max())
        elif pa.types.is_list(ca.type):
            fa = np.asarray(ca.combine_chunks().flatten().flatten())
            fb = np.asarray(cb.combine_chunks().flatten().flatten())
            assert fa.shape == fb.shape and np.abs(fa - fb).max() <= tol, name
            for col in (ca, cb):  # (n, k, 2) nested lists
                assert set(pc.list_value_length(col).to_pylist()) == {fa.size // (2 * len(col))}, name
                assert set(pc.list_value_length(pc.list_flatten(col)).to_pylist()) == {2}, name
        else:
            assert ca.combine_chunks().equals(cb.combine_chunks()), name


def test_simulated_fleet(sim_lake: Path) -> None:
    ref, got = build_both(sim_lake, threads=2)
    assert got.counts["shards"] == 2 and got.counts["states"] > 10_000 and got.counts["gaps"] > 0
    assert_same(ref, got)


def ok_disagrees_with_reason(files: list[DriveFile]) -> int:
    """Rows of typed_rows whose ``ok`` (read by the order check) is not exactly ``reason IS NULL``."""
    con = connect(1)
    for name, value in StatesConfig().sql_variables().items():
        con.execute(f"SET VARIABLE {name} = ?", [value])
    register_drive_rows(con, files)
    return con.sql("SELECT count(*) FROM typed_rows WHERE ok IS DISTINCT FROM (reason IS NULL)").fetchall()[0][0]


@pytest.mark.parametrize("name", list(CASES), ids=list(CASES))
def test_bad_input_matrix(name: str, tmp_path: Path) -> None:
    root = tmp_path / "lake"
    CASES[name](root)
    files = lake_files(root)
    assert_same(*build_both(root, files))
    if not name.startswith("corrupt_"):
        assert ok_disagrees_with_reason(files) == 0


# ---- inputs aimed at the numba passes ------------------------------------------------------------


def wavy(log_id: str, n: int, *, start: int, hz: float = 10.0, seed: int = 0) -> pa.Table:
    """A curving drive with irregular sampling (jitter up to ±30 % of the period)."""
    rng = np.random.default_rng(seed)
    dt_us = 1e6 / hz
    t = start + np.round(np.arange(n) * dt_us + rng.uniform(-0.3, 0.3, n) * dt_us).astype(np.int64)
    s = (t - start) * 1e-6
    yaw = 0.4 + 0.3 * np.sin(0.05 * s)
    return pa.table({
        "log_id": pa.array([log_id] * n, pa.string()), "timestamp_us": pa.array(t, pa.int64()),
        "x": 50.0 * np.sin(0.02 * s) + 8.0 * s, "y": 30.0 * np.cos(0.03 * s) + 2.0 * s,
        "yaw": np.angle(np.exp(1j * yaw)),
    })


def test_interleaved_and_split_logs(tmp_path: Path) -> None:
    a, b = wavy("a", 900, start=T0, seed=1), wavy("b", 700, start=T0 + 3 * US, seed=2)
    order = np.argsort(np.r_[a.column("timestamp_us").to_numpy(), b.column("timestamp_us").to_numpy()])
    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=v1/part-00000.parquet", pa.concat_tables([a, b]).take(order))
    c = wavy("c", 1200, start=T0, seed=3)
    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=v2/part-00001.parquet", c.slice(600))
    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=v2/part-00000.parquet", c.slice(0, 620))  # 20 overlap
    ref, got = build_both(tmp_path)
    assert got.counts["logs_reordered_or_duplicated"] == 3
    assert got.counts["rows_quarantined"] == {"duplicate_timestamp": 20}
    assert_same(ref, got)


def test_log_running_across_a_date_boundary(tmp_path: Path) -> None:
    # the end of log a under one date and its continuation under the next, in adjacent files:
    # one increasing run in scan order, but two (date, log) groups
    a = wavy("a", 1500, start=T0, seed=4)
    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=v1/part-00000.parquet", a.slice(0, 800))
    put(tmp_path, "drive_logs/date=2024-01-02/vehicle_id=v1/part-00000.parquet", a.slice(800))
    ref, got = build_both(tmp_path)
    assert got.counts["logs_reordered_or_duplicated"] == 0
    assert {d.isoformat() for d in got.states.column("date").to_pylist()} == {"2024-01-01", "2024-01-02"}
    assert_same(ref, got)


def test_duplicates_resolve_by_file_name_whatever_the_file_order(tmp_path: Path) -> None:
    t = wavy("d", 600, start=T0, seed=5)
    moved = t.set_column(2, "x", pa.array(t.column("x").to_numpy() + 0.5))  # same times, other poses
    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=v1/part-00000.parquet", t.slice(0, 400))
    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=v1-b/part-00000.parquet", moved.slice(300))
    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=v1/part-00001.parquet", t.slice(400))
    files = lake_files(tmp_path)
    ref, got = build_both(tmp_path, files)
    assert got.counts["rows_quarantined"] == {"duplicate_timestamp": 300}
    assert_same(ref, got)
    ref_r, got_r = build_both(tmp_path, files[::-1])
    assert_same(ref_r, got_r)
    assert_same(ref, got_r)


@pytest.mark.parametrize("max_gap_s", [0.5, 1.7], ids=["default-gap", "wide-gap"])
def test_gaps_and_samples_on_the_grid(tmp_path: Path, max_gap_s: float) -> None:
    t = wavy("g", 2000, start=T0 - T0 % 500_000, hz=4.0, seed=6)
    i = np.arange(t.num_rows)
    jitter = np.random.default_rng(6).integers(-60_000, 60_000, t.num_rows)
    ts = T0 - T0 % 500_000 + i * 250_000 + np.where(i % 4 == 0, 0, jitter)  # every 4th sample on the grid
    keep = np.ones(t.num_rows, bool)
    keep[100:104] = keep[500:507] = keep[900:902] = keep[1300:1312] = False  # gaps of 0.75 … 3.25 s
    t = t.set_column(1, "timestamp_us", pa.array(ts, pa.int64())).filter(pa.array(keep))
    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=v1/part-00000.parquet", t)
    ref, got = build_both(tmp_path, config=StatesConfig(max_gap_s=max_gap_s))
    assert got.counts["gaps"] == (4 if max_gap_s < 1 else 2) and got.counts["states"] > 400
    assert_same(ref, got)


def test_extra_columns_of_many_types_and_optional_values(tmp_path: Path) -> None:
    n = 700
    t = wavy("e", n, start=T0, seed=7)
    rng = np.random.default_rng(8)
    speed = rng.normal(10, 1, n)
    speed[rng.integers(0, n, 40)] = np.nan
    speed[rng.integers(0, n, 5)] = np.inf
    extra = {
        "speed": pa.array(speed, mask=rng.random(n) < 0.05),
        "yaw_rate": pa.array(rng.normal(0, 0.1, n)),
        "vehicle_id": pa.array([None if i % 97 == 0 else "car-7" for i in range(n)], pa.string()),
        "lane": pa.array([None if i % 5 == 0 else f"l{i % 3}" for i in range(n)], pa.string()),
        "count": pa.array(np.arange(n, dtype=np.int64)),
        "ratio": pa.array(np.where(np.arange(n) % 11 == 0, np.nan, np.linspace(0, 1, n))),
        "flag": pa.array(np.arange(n) % 2 == 0),
        "day": pa.array([dt.date(2024, 1, 1)] * n, pa.date32()),
        "seen": pa.array(t.column("timestamp_us").to_numpy(), pa.timestamp("us")),
        "tags": pa.array([[i % 3, i % 5] for i in range(n)], pa.list_(pa.int32())),
        "meta": pa.array([{"k": i % 4, "s": "x"} for i in range(n)]),
    }
    for k, v in extra.items():
        t = t.append_column(k, v)
    put(tmp_path, "drive_logs/date=2024-01-01/part-00000.parquet", t)
    put(tmp_path, "drive_logs/date=2024-01-01/part-00001.parquet", wavy("f", 400, start=T0, seed=9))
    ref, got = build_both(tmp_path)
    assert got.counts["optional_values_nulled"] > 0
    assert {"log", "mixed", "derived"} >= set(got.states.column("kinematics_source").to_pylist())
    assert_same(ref, got)


def test_extra_columns_with_few_distinct_values(tmp_path: Path) -> None:
    # written once per distinct value: -0.0 and 0.0 (and NULL and NaN) must stay apart
    n = 900
    t = wavy("p", n, start=T0, seed=10)
    i = np.arange(n)
    limit = np.choose(i // 50 % 4, [0.0, -0.0, np.nan, 13.9])
    t = t.append_column("limit", pa.array(limit, mask=i // 50 % 5 == 4))
    t = t.append_column("lane", pa.array([None if k // 70 % 3 == 0 else f"l{k // 70 % 2}" for k in i], pa.string()))
    t = t.append_column("level", pa.array(i // 120 % 3, pa.int16(), mask=i // 120 % 4 == 3))
    t = t.append_column("flag", pa.array(i // 90 % 2 == 0))
    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=v1/part-00000.parquet", t)
    ref, got = build_both(tmp_path)
    extras = set(got.states.column("extra").to_pylist())
    assert 10 < len(extras) < got.states.num_rows
    # each state's extra is that of its source row, the first sample at or after the keyframe, with
    # -0.0 kept; the SQL reference reads it back as 0.0 (arg_min over a struct compares DuckDB sort
    # keys, which fold -0.0 into 0.0)
    ts = t.column("timestamp_us").to_numpy()
    src = np.searchsorted(ts, got.states.column("timestamp_us").to_numpy())
    for e, j in zip(got.states.column("extra").to_pylist(), src, strict=True):
        got_e = json.loads(e)
        want = {k: t.column(k)[j].as_py() for k in ("lane", "level", "flag")}
        assert {k: got_e.get(k) for k in want} == want, (e, want)
        lim = got_e.get("limit")
        if i[j] // 50 % 5 == 4:
            assert lim is None, e
        elif math.isnan(limit[j]):
            assert math.isnan(lim), e
        else:
            assert lim == limit[j] and math.copysign(1, lim) == math.copysign(1, limit[j]), (e, limit[j])
    assert any('"limit":-0.0' in e for e in extras) and any('"limit":0.0' in e for e in extras)
    col = got.states.column("extra")
    got.states = got.states.set_column(got.states.schema.get_field_index("extra"), "extra",
                                       pc.replace_substring(col, '"limit":-0.0', '"limit":0.0'))
    assert_same(ref, got)


def test_no_good_row_at_all(tmp_path: Path) -> None:
    t = straight("z", 20, yaw=0.0, start=T0)
    put(tmp_path, "drive_logs/date=2024-01-01/part-00000.parquet",
        t.set_column(2, "x", pa.array(np.full(t.num_rows, np.nan))))
    ref, got = build_both(tmp_path)
    assert got.states.num_rows == 0 and got.counts["rows_quarantined"] == {"non_finite_pose": t.num_rows}
    assert_same(ref, got)


@pytest.mark.parametrize("seed", range(4))
def test_random_defects(tmp_path: Path, seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    for v in range(3):
        parts = []
        for k in range(2):
            t = wavy(f"v{v}-{k}", int(rng.integers(300, 900)), start=T0 + int(rng.integers(0, 60)) * US, seed=seed)
            x = t.column("x").to_numpy().copy()
            for i in rng.integers(5, t.num_rows - 5, 3):  # teleports and spikes
                if rng.random() < 0.5:
                    x[i:] += rng.uniform(3, 60)
                else:
                    x[i] += rng.uniform(3, 60)
            t = t.set_column(2, "x", pa.array(x))
            keep = rng.random(t.num_rows) > 0.03  # dropouts, some of them long
            keep[int(rng.integers(0, t.num_rows - 20)):][:int(rng.integers(0, 20))] = False
            t = t.filter(pa.array(keep))
            if rng.random() < 0.5:  # duplicated stretch
                i = int(rng.integers(0, t.num_rows - 10))
                t = pa.concat_tables([t, t.slice(i, 10)])
            if rng.random() < 0.3:
                t = t.take(rng.permutation(t.num_rows))
            parts.append(t)
        put(tmp_path, f"drive_logs/date=2024-01-0{1 + v % 2}/vehicle_id=v{v}/part-00000.parquet",
            pa.concat_tables(parts))
    ref, got = build_both(tmp_path, threads=2)
    assert got.counts["states"] > 0
    assert_same(ref, got)


def test_unknown_engine_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="engine"):
        build_states([], engine="pandas")


def test_kernel_passes_match_a_direct_loop() -> None:
    """The bucket pass on a hand-made log: first/last rows, line-fit residual and interval flags."""
    from curation.states import _kernels

    step = 500_000
    ts = np.array([0, 100_000, 400_000, 500_000, 900_000, 2_000_000, 2_100_000, 2_200_000], np.int64) + 10 * step
    x = np.array([0.0, 1.0, 4.0, 5.0, 9.0, 20.0, 121.0, 22.0])
    y = np.zeros_like(x)
    n = ts.size
    h = np.zeros(n, np.uint64)
    out = _kernels.pose_buckets(np.arange(n), h, np.zeros(1, np.int32), np.zeros(n, np.int32), ts, x, y,
                                np.zeros(n, np.int32), step, 500_000, 2.0, 70.0)
    group_start, b, cnt, f_row, l_row, rss, vx, _, _, pb, gap, inner, _, boundary, ok = out
    assert b.tolist() == [10, 11, 14] and cnt.tolist() == [3, 2, 3]
    assert f_row.tolist() == [0, 3, 5] and l_row.tolist() == [2, 4, 7]
    assert group_start.tolist() == [True, False, False] and pb.tolist() == [-1, 10, 11]
    assert gap.tolist() == [-1, 100_000, 1_100_000]
    assert math.isclose(vx[0], 10.0) and rss[0] < 1e-12 and not inner[0]
    assert inner[2]  # 121 m among 20 and 22: a spike inside the bucket
    assert ok.tolist() == [False, True, False] and not boundary.any()


def test_vehicle_id_from_path_column_or_both_and_other_partition_keys(tmp_path: Path) -> None:
    # vehicle_id only in the path, only as a column, in both (the path wins), and an extra
    # partition key in some paths: the per-file values are looked up by file, not joined per row
    n = 500

    def with_vehicle(t: pa.Table, v: str) -> pa.Table:
        return t.append_column("vehicle_id", pa.array([v] * t.num_rows, pa.string()))

    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=p1/part-00000.parquet", wavy("a", n, start=T0, seed=11))
    put(tmp_path, "drive_logs/date=2024-01-01/part-00001.parquet", with_vehicle(wavy("b", n, start=T0, seed=12), "c2"))
    put(tmp_path, "drive_logs/date=2024-01-01/vehicle_id=p3/part-00002.parquet",
        with_vehicle(wavy("c", n, start=T0, seed=13), "c3"))
    put(tmp_path, "drive_logs/date=2024-01-01/fleet=north/vehicle_id=p4/part-00000.parquet",
        wavy("d", n, start=T0, seed=14))
    ref, got = build_both(tmp_path)
    assert_same(ref, got)
    vid = dict(zip(got.states.column("log_id").to_pylist(), got.states.column("vehicle_id").to_pylist(), strict=True))
    assert vid == {"a": "p1", "b": "c2", "c": "p3", "d": "p4"}
    extra = dict(zip(got.states.column("log_id").to_pylist(), got.states.column("extra").to_pylist(), strict=True))
    assert extra["d"] == '{"fleet":"north"}' and extra["a"] is None
