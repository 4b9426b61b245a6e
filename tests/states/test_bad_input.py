"""The bad-input matrix of the states stage (SPEC §8).

Every case starts from the same small clean lake (three straight 10-Hz drives whose timestamps are
off the 500-ms grid) and adds ONE defect. For each case the run must complete, the quarantine table
and the run record must name the defect with exact counts, every good log's states must be exactly
those of the clean lake (ids and values), the defective log must keep exactly the keyframes whose
8-s window [t-2 s, t+6 s] the defect does not touch, and no state_id may appear twice.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from curation.lake import Lake
from curation.states import run_states

# ---- the clean base lake ------------------------------------------------------------------------

US = 1_000_000
STEP = 500_000
T0 = 1_700_000_000_000_000 + 123_457  # NOT on the 500-ms grid
DAY = 86_400 * US

A = "drive_logs/date=2024-01-01/vehicle_id=v1/part-00000.parquet"
B = "drive_logs/date=2024-01-01/vehicle_id=v2/part-00000.parquet"
C = "drive_logs/date=2024-01-02/vehicle_id=v1/part-00000.parquet"
D = "drive_logs/date=2024-01-01/vehicle_id=v3/part-00000.parquet"  # where cases add a file

FILE_REASONS = {"not_parquet", "corrupt_file", "empty_file", "missing_columns", "mistyped_columns",
                "no_date_partition", "bad_partition"}
COMPARED = ("date", "vehicle_id", "x", "y", "yaw", "v", "a", "h", "kinematics_source", "fut_xy",
            "past_xy", "extra")


def straight(log_id: str, dur_s: float, *, yaw: float, start: int, x0: float = 1000.0,
             y0: float = 2000.0, speed: float = 10.0) -> pa.Table:
    """A straight drive at constant speed, sampled at 10 Hz."""
    n = int(round(dur_s * 10)) + 1
    t = start + np.arange(n, dtype=np.int64) * 100_000
    s = (t - start) * 1e-6 * speed
    return pa.table({
        "log_id": pa.array([log_id] * n, pa.string()),
        "timestamp_us": pa.array(t, pa.int64()),
        "x": pa.array(x0 + s * math.cos(yaw), pa.float64()),
        "y": pa.array(y0 + s * math.sin(yaw), pa.float64()),
        "yaw": pa.array(np.full(n, yaw), pa.float64()),
    })


def base_tables() -> dict[str, pa.Table]:
    return {
        A: straight("a", 60, yaw=0.3, start=T0),
        B: straight("b", 90, yaw=-2.0, start=T0 + 7 * US, x0=-500.0),
        C: straight("c", 60, yaw=1.0, start=T0 + DAY, y0=-3000.0),
    }


def put(root: Path, rel: str, table: pa.Table, **kw: Any) -> Path:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, p, **kw)
    return p


def put_bytes(root: Path, rel: str, data: bytes) -> Path:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return p


def make_base(root: Path) -> dict[str, pa.Table]:
    tabs = base_tables()
    for rel, t in tabs.items():
        put(root, rel, t)
    return tabs


def ts_of(t: pa.Table) -> np.ndarray:
    return t.column("timestamp_us").to_numpy()


def with_col(t: pa.Table, name: str, values: Any, typ: pa.DataType | None = None) -> pa.Table:
    arr = pa.array(values, typ) if typ is not None else pa.array(values)
    if name in t.column_names:
        return t.set_column(t.schema.get_field_index(name), name, arr)
    return t.append_column(name, arr)


def expected_keyframes(ts: np.ndarray, bad: list[tuple[int, int]] = (), max_gap_us: int = STEP) -> set[int]:
    """Independent oracle of SPEC §2: grid keyframes K with samples covering [K-2 s, K+6 s] and no
    gap (> max_gap) nor bad interval (a, b) intersecting that window."""
    ts = np.sort(np.asarray(ts, dtype=np.int64))
    bad = list(bad)
    d = np.diff(ts)
    bad += [(int(ts[i]), int(ts[i + 1])) for i in np.flatnonzero(d > max_gap_us)]
    first_k = -(-(int(ts[0]) + 2 * US) // STEP) * STEP
    last_k = (int(ts[-1]) - 6 * US) // STEP * STEP
    return {k for k in range(first_k, last_k + 1, STEP)
            if not any(k - 2 * US < b and k + 6 * US > a for a, b in bad)}


# ---- what a case expects -------------------------------------------------------------------------


@dataclass
class Expect:
    #: quarantine records as (reason, source_file, log_id, rows), compared as a multiset
    quarantine: list[tuple[str, str | None, str | None, int]] = field(default_factory=list)
    #: reason -> sorted timestamp_us of its records (checked when given)
    q_timestamps: dict[str, list[int | None]] = field(default_factory=dict)
    #: reason -> expected date of all its records (checked when given)
    q_dates: dict[str, str | None] = field(default_factory=dict)
    #: extra exact counts in the run record (beyond the ones derived from ``quarantine``)
    counts: dict[str, Any] = field(default_factory=dict)
    #: log_id -> its expected keyframe set (default: the clean lake's); empty set: no states
    logs: dict[str, set[int]] = field(default_factory=dict)
    #: log_id -> columns not compared with the clean lake (checked by ``check`` instead)
    skip: dict[str, set[str]] = field(default_factory=dict)
    #: log_id -> absolute tolerance of the value comparison (default 1e-6)
    tol: dict[str, float] = field(default_factory=dict)
    #: further assertions: check(states_by_id, quarantine_rows, counts) -> list of problems
    check: Callable[[dict[str, dict], list[dict], dict], list[str]] | None = None


def row_defect(column: str, index: int, value: Any, reason: str, *, log_id: str | None = "a",
               typ: pa.DataType | None = None) -> Callable[[Path], Expect]:
    """One bad value in row ``index`` of log a: exactly that row is quarantined, nothing else changes
    (the row is off the grid and its neighbours are 200 ms apart, within the gap tolerance)."""

    def case(root: Path) -> Expect:
        tabs = make_base(root)
        t = tabs[A]
        ts = int(ts_of(t)[index])
        vals = t.column(column).to_pylist()
        vals[index] = value
        put(root, A, with_col(t, column, vals, typ or t.schema.field(column).type))
        return Expect(quarantine=[(reason, A, log_id, 1)],
                      q_timestamps={reason: [value if column == "timestamp_us" else ts]},
                      q_dates={reason: "2024-01-01"})

    return case


def whole_file_rows_bad(scale: Callable[[np.ndarray], np.ndarray], reason: str) -> Callable[[Path], Expect]:
    """An extra file (log d) whose every row is bad: one quarantine record per row, no states."""

    def case(root: Path) -> Expect:
        make_base(root)
        t = straight("d", 30, yaw=0.0, start=T0 + 3 * US)
        bad_ts = scale(ts_of(t))
        put(root, D, with_col(t, "timestamp_us", bad_ts, pa.int64()))
        return Expect(quarantine=[(reason, D, "d", 1)] * t.num_rows,
                      q_timestamps={reason: sorted(int(v) for v in bad_ts)}, logs={"d": set()})

    return case


def file_problem(build: Callable[[Path], tuple[str, int]], reason: str) -> Callable[[Path], Expect]:
    """An extra file that must be set aside whole; build returns (relative path, rows it holds)."""

    def case(root: Path) -> Expect:
        make_base(root)
        rel, rows = build(root)
        return Expect(quarantine=[(reason, rel, None, rows)], logs={"d": set()})

    return case


def _d_table() -> pa.Table:
    return straight("d", 60, yaw=0.5, start=T0 + 2 * US, x0=5000.0)


def _missing_column(root: Path) -> tuple[str, int]:
    t = _d_table().drop_columns(["yaw"])
    put(root, D, t)
    return D, t.num_rows


def _mistyped_column(root: Path) -> tuple[str, int]:
    t = _d_table()
    t = with_col(t, "yaw", [bool(i % 2) for i in range(t.num_rows)], pa.bool_())
    put(root, D, t)
    return D, t.num_rows


def _empty_file(root: Path) -> tuple[str, int]:
    put(root, D, _d_table().slice(0, 0))
    return D, 0


def _random_bytes(root: Path) -> tuple[str, int]:
    put_bytes(root, D, np.random.default_rng(1).bytes(4096))
    return D, 0


def _truncated(root: Path) -> tuple[str, int]:
    p = put(root, D, _d_table())
    data = p.read_bytes()
    assert data[:4] == b"PAR1"
    p.write_bytes(data[: int(len(data) * 0.6)])  # valid header, no footer
    return D, 0


def _corrupt_page(where: str) -> Callable[[Path], tuple[str, int]]:
    """A valid footer over a column chunk that cannot be decoded (checked: the footer still reads)."""

    def build(root: Path) -> tuple[str, int]:
        t = _d_table()
        comp = "snappy" if where == "page_header" else "gzip"
        p = put(root, D, t, use_dictionary=False, compression=comp)
        cc = pq.read_metadata(p).row_group(0).column(2)  # x
        assert cc.path_in_schema == "x"
        off = cc.data_page_offset if where == "page_header" else cc.data_page_offset + cc.total_compressed_size // 2
        data = bytearray(p.read_bytes())
        data[off: off + 32] = bytes(range(7, 7 + 32 * 5, 5))
        p.write_bytes(bytes(data))
        assert pq.read_metadata(p).num_rows == t.num_rows
        return D, t.num_rows

    return build


# ---- the cases -----------------------------------------------------------------------------------


def case_x_strings_parseable(root: Path) -> Expect:
    tabs = make_base(root)
    t = tabs[A]
    put(root, A, with_col(t, "x", [repr(v) for v in t.column("x").to_pylist()], pa.string()))
    return Expect(tol={"a": 1e-9})


def case_x_strings_unparseable(root: Path) -> Expect:
    tabs = make_base(root)
    t = tabs[A]
    xs = [repr(v) for v in t.column("x").to_pylist()]
    bad = [10, 11, 250]
    xs[10], xs[11], xs[250] = "abc", "", "1,5e3"
    put(root, A, with_col(t, "x", xs, pa.string()))
    ts = ts_of(t)
    return Expect(quarantine=[("missing_pose", A, "a", 1)] * 3,
                  q_timestamps={"missing_pose": [int(ts[i]) for i in bad]})


def case_exact_duplicate_rows(root: Path) -> Expect:
    tabs = make_base(root)
    t = tabs[A]
    put(root, A, pa.concat_tables([t, t.slice(50, 10)]))
    return Expect(quarantine=[("duplicate_timestamp", A, "a", 1)] * 10,
                  q_timestamps={"duplicate_timestamp": [int(v) for v in ts_of(t)[50:60]]},
                  counts={"logs_reordered_or_duplicated": 1})


def case_duplicate_timestamp_conflicting(root: Path) -> Expect:
    tabs = make_base(root)
    t = tabs[A]
    other = t.slice(70, 1)
    other = with_col(other, "x", [other.column("x")[0].as_py() + 5.0], pa.float64())
    other = with_col(other, "y", [other.column("y")[0].as_py() - 3.0], pa.float64())
    put(root, A, pa.concat_tables([t.slice(0, 71), other, t.slice(71)]))
    return Expect(quarantine=[("duplicate_timestamp", A, "a", 1)],
                  q_timestamps={"duplicate_timestamp": [int(ts_of(t)[70])]},
                  counts={"logs_reordered_or_duplicated": 1})


def case_shuffled_rows(root: Path) -> Expect:
    tabs = make_base(root)
    t = tabs[A]
    put(root, A, t.take(np.random.default_rng(5).permutation(t.num_rows)))
    return Expect(counts={"logs_reordered_or_duplicated": 1}, tol={"a": 1e-9})


def _jump(k: int, spike: bool) -> Callable[[Path], Expect]:
    """Log a's x moves 50 m at sample k: for the rest of the log (teleport) or for that one sample
    (spike). Exactly the keyframes whose window overlaps the bad interval(s) are dropped."""

    def case(root: Path) -> Expect:
        tabs = make_base(root)
        t = tabs[A]
        ts = ts_of(t)
        x = t.column("x").to_numpy().copy()
        if spike:
            x[k] += 50.0
            bad = (int(ts[k - 1]), int(ts[k + 1]))
        else:
            x[k:] += 50.0
            bad = (int(ts[k - 1]), int(ts[k]))
        put(root, A, with_col(t, "x", x, pa.float64()))

        def check(states: dict, q: list[dict], counts: dict) -> list[str]:
            # the record points at the defect: within the 500-ms bucket of the jump, not elsewhere
            out = []
            for r in q:
                if not bad[0] - STEP <= r["timestamp_us"] <= bad[1]:
                    out.append(f"position_jump record far from the defect {bad}: {r}")
            return out

        expect = Expect(logs={"a": expected_keyframes(ts, [bad])}, skip={"a": {"x", "y"}}, check=check)
        if spike:
            # one or two records (jump out, jump back), all at the spike; checked by ``check``
            expect.quarantine = None  # type: ignore[assignment]
        else:
            expect.quarantine = [("position_jump", None, "a", 1)]
        return expect

    return case


def case_gap_3s(root: Path) -> Expect:
    tabs = make_base(root)
    t = tabs[A]
    ts = ts_of(t)
    keep = np.r_[0:300, 329:t.num_rows]  # ts[329] - ts[299] = 3.0 s
    assert ts[329] - ts[299] == 3 * US
    put(root, A, t.take(keep))
    exp = expected_keyframes(ts[keep])
    assert exp == expected_keyframes(ts, [(int(ts[299]), int(ts[329]))])
    return Expect(logs={"a": exp}, counts={"gaps": 1, "gap_seconds": 3.0})


W_YAW0, W_RATE, W_V = math.pi - 0.15, 0.01, 10.0


def _wrap(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def case_yaw_wraparound(root: Path) -> Expect:
    """Log w turns slowly left through heading ±π (yaw written wrapped to [-π, π))."""
    make_base(root)
    n = 601
    t = T0 + 5 * US + np.arange(n, dtype=np.int64) * 100_000
    s = (t - t[0]) * 1e-6
    psi = W_YAW0 + W_RATE * s
    r = W_V / W_RATE
    x = 100.0 + r * (np.sin(psi) - math.sin(W_YAW0))
    y = 200.0 - r * (np.cos(psi) - math.cos(W_YAW0))
    yaw = _wrap(psi)
    assert yaw.min() < -3.0 and yaw.max() > 3.0  # it does cross ±π
    put(root, D, pa.table({"log_id": ["w"] * n, "timestamp_us": t, "x": x, "y": y, "yaw": yaw}))

    def check(states: dict, q: list[dict], counts: dict) -> list[str]:
        out = []
        for sid, st in states.items():
            if st["log_id"] != "w":
                continue
            k = st["timestamp_us"]
            tk = (k - t[0]) * 1e-6
            pk = W_YAW0 + W_RATE * tk
            if abs(st["h"] - W_RATE) > 1e-6:
                out.append(f"{sid}: h={st['h']} (expected {W_RATE})")
            if not -math.pi <= st["yaw"] <= math.pi or abs(_wrap(st["yaw"] - pk)) > 1e-6:
                out.append(f"{sid}: yaw={st['yaw']} (expected {float(_wrap(pk))})")
            if abs(st["v"] - W_V) > 1e-4 or abs(st["a"]) > 1e-4:
                out.append(f"{sid}: v={st['v']} a={st['a']}")
            for i, (fx, fy) in enumerate(st["fut_xy"], start=1):
                dpsi = W_RATE * 0.5 * i
                ex, ey = r * math.sin(dpsi), r * (1 - math.cos(dpsi))
                if abs(fx - ex) > 1e-3 or abs(fy - ey) > 1e-3:
                    out.append(f"{sid}: fut_xy[{i}]=({fx}, {fy}) expected ({ex}, {ey})")
                    break
        return out

    return Expect(logs={"w": expected_keyframes(t)}, check=check)


def case_schema_drift(root: Path) -> Expect:
    """2024-01-02 has float32 poses and an extra column; 2024-01-01's log a has a speed column."""
    tabs = make_base(root)
    c = tabs[C]
    lanes = [f"lane{i // 100}" for i in range(c.num_rows)]
    c32 = pa.table({
        "log_id": c.column("log_id"), "timestamp_us": c.column("timestamp_us"),
        "x": c.column("x").cast(pa.float32()), "y": c.column("y").cast(pa.float32()),
        "yaw": c.column("yaw").cast(pa.float32()), "lane": pa.array(lanes, pa.string()),
    })
    put(root, C, c32)
    a = tabs[A]
    put(root, A, with_col(a, "speed", np.full(a.num_rows, 10.25), pa.float64()))
    ts_c = ts_of(c)

    def check(states: dict, q: list[dict], counts: dict) -> list[str]:
        out = []
        for sid, st in states.items():
            if st["log_id"] == "a" and (st["v"] != 10.25 or st["kinematics_source"] != "mixed"):
                out.append(f"{sid}: v={st['v']} source={st['kinematics_source']} (log speed 10.25, mixed)")
            if st["log_id"] == "c":
                # extra: the lane of the first sample at or after the keyframe
                i = int(np.searchsorted(ts_c, st["timestamp_us"]))
                want = {"lane": lanes[i]}
                if st["extra"] is None or json.loads(st["extra"]) != want:
                    out.append(f"{sid}: extra={st['extra']!r} expected {want}")
        return out

    return Expect(skip={"a": {"v", "kinematics_source"}, "c": {"extra"}}, tol={"c": 2e-3}, check=check)


def case_invalid_date_partition(root: Path) -> Expect:
    make_base(root)
    rel = "drive_logs/date=2024-13-45/vehicle_id=v1/part-00000.parquet"
    t = _d_table()
    put(root, rel, t)
    return Expect(quarantine=[("bad_partition", rel, None, t.num_rows)], q_dates={"bad_partition": None},
                  logs={"d": set()})


def case_non_date_partition(root: Path) -> Expect:
    make_base(root)
    rel = "drive_logs/date=latest/part-00000.parquet"
    t = _d_table()
    put(root, rel, t)
    return Expect(quarantine=[("bad_partition", rel, None, t.num_rows)], logs={"d": set()})


def case_file_outside_date(root: Path) -> Expect:
    make_base(root)
    t = _d_table()
    r1, r2 = "drive_logs/stray.parquet", "drive_logs/vehicle_id=v9/part-00000.parquet"
    put(root, r1, t)
    put(root, r2, t)
    return Expect(quarantine=[("no_date_partition", r1, None, t.num_rows),
                              ("no_date_partition", r2, None, t.num_rows)],
                  q_dates={"no_date_partition": None}, logs={"d": set()})


def case_same_partition_twice(root: Path) -> Expect:
    make_base(root)
    t = straight("e", 40, yaw=2.5, start=T0 + 4 * DAY + 1 * US)
    r1 = "drive_logs/date=2024-01-05/vehicle_id=v1/part-00000.parquet"
    r2 = "drive_logs/date=2024-1-5/vehicle_id=v1/part-00000.parquet"
    put(root, r1, t)
    put(root, r2, t)

    def check(states: dict, q: list[dict], counts: dict) -> list[str]:
        bad = [s for s in states.values() if s["log_id"] == "e" and str(s["date"]) != "2024-01-05"]
        return [f"state of e under the wrong date: {s['state_id']} {s['date']}" for s in bad[:3]]

    return Expect(quarantine=[("duplicate_timestamp", r2, "e", 1)] * t.num_rows,
                  q_timestamps={"duplicate_timestamp": sorted(int(v) for v in ts_of(t))},
                  q_dates={"duplicate_timestamp": "2024-01-05"},
                  counts={"logs_reordered_or_duplicated": 1, "dates": 3},
                  logs={"e": expected_keyframes(ts_of(t))}, check=check)


def _copied_log(incremental: bool) -> Callable[[Path], Expect]:
    """Log a's file copied under date=2024-01-03: its states stay under 2024-01-01 only."""

    def case(root: Path) -> Expect:
        tabs = make_base(root)
        if incremental:
            run_states(root)
        put(root, "drive_logs/date=2024-01-03/vehicle_id=v1/part-00000.parquet", tabs[A])
        n = len(expected_keyframes(ts_of(tabs[A])))

        def check(states: dict, q: list[dict], counts: dict) -> list[str]:
            bad = [s for s in states.values() if s["log_id"] == "a" and str(s["date"]) != "2024-01-01"]
            return [f"{len(bad)} states of log a kept under another date"] if bad else []

        return Expect(quarantine=[("state_in_other_partition", None, "a", 1)] * n,
                      q_dates={"state_in_other_partition": "2024-01-03"},
                      counts={"dates": 1 if incremental else 3}, check=check)

    return case


def case_nan_speed(root: Path) -> Expect:
    """Log a has a speed column (10.5, deliberately not the true 10 m/s); the sample right after
    the keyframe at +20 s has speed NaN: that keyframe falls back to finite differences."""
    tabs = make_base(root)
    t = tabs[A]
    ts = ts_of(t)
    kf = 1_700_000_020_000_000
    i = int(np.searchsorted(ts, kf))
    assert ts[i - 1] < kf < ts[i]
    speed = np.full(t.num_rows, 10.5)
    speed[i] = np.nan
    put(root, A, with_col(t, "speed", speed, pa.float64()))

    def check(states: dict, q: list[dict], counts: dict) -> list[str]:
        out = []
        for sid, st in states.items():
            if st["log_id"] != "a":
                continue
            want = (10.0, "derived") if st["timestamp_us"] == kf else (10.5, "mixed")
            if abs(st["v"] - want[0]) > 1e-6 or st["kinematics_source"] != want[1]:
                out.append(f"{sid}: v={st['v']} source={st['kinematics_source']}, expected {want}")
        if f"a@{kf}" not in states:
            out.append(f"keyframe a@{kf} missing")
        return out

    return Expect(counts={"optional_values_nulled": 1}, skip={"a": {"v", "kinematics_source"}}, check=check)


def case_non_parquet_and_markers(root: Path) -> Expect:
    make_base(root)
    notes = "drive_logs/date=2024-01-01/notes.txt"
    put_bytes(root, notes, b"the lidar was dirty today\n")
    put_bytes(root, "drive_logs/date=2024-01-01/_SUCCESS", b"")
    put_bytes(root, "drive_logs/date=2024-01-01/vehicle_id=v1/.part-00000.parquet.crc", b"\x00" * 12)
    return Expect(quarantine=[("not_parquet", notes, None, 0)], counts={"files_ignored": 2})


CASES: dict[str, Callable[[Path], Expect]] = {
    "nan_x": row_defect("x", 100, float("nan"), "non_finite_pose"),
    "inf_y": row_defect("y", 200, float("inf"), "non_finite_pose"),
    "neg_inf_yaw": row_defect("yaw", 201, float("-inf"), "non_finite_pose"),
    "null_yaw": row_defect("yaw", 150, None, "missing_pose"),
    "null_x": row_defect("x", 151, None, "missing_pose"),
    "x_out_of_range": row_defect("x", 152, 1e9, "pose_out_of_range"),
    "null_log_id": row_defect("log_id", 120, None, "missing_log_id", log_id=None),
    "empty_log_id": row_defect("log_id", 121, "", "missing_log_id", log_id=""),
    "null_timestamp": row_defect("timestamp_us", 130, None, "missing_timestamp"),
    "one_timestamp_in_ns": row_defect("timestamp_us", 131, (T0 + 13_100_000) * 1000, "timestamp_out_of_range"),
    "timestamps_in_seconds": whole_file_rows_bad(lambda t: t // US, "timestamp_out_of_range"),
    "timestamps_in_ms": whole_file_rows_bad(lambda t: t // 1000, "timestamp_out_of_range"),
    "timestamps_in_ns": whole_file_rows_bad(lambda t: t * 1000, "timestamp_out_of_range"),
    "x_strings_parseable": case_x_strings_parseable,
    "x_strings_unparseable": case_x_strings_unparseable,
    "missing_column": file_problem(_missing_column, "missing_columns"),
    "mistyped_column": file_problem(_mistyped_column, "mistyped_columns"),
    "empty_file": file_problem(_empty_file, "empty_file"),
    "corrupt_random_bytes": file_problem(_random_bytes, "corrupt_file"),
    "truncated_footer": file_problem(_truncated, "corrupt_file"),
    "corrupt_page_header": file_problem(_corrupt_page("page_header"), "corrupt_file"),
    "corrupt_compressed_page": file_problem(_corrupt_page("gzip_data"), "corrupt_file"),
    "exact_duplicate_rows": case_exact_duplicate_rows,
    "duplicate_ts_conflicting": case_duplicate_timestamp_conflicting,
    "shuffled_rows": case_shuffled_rows,
    "teleport_at_bucket_edge": _jump(304, spike=False),  # samples 303|304 straddle the grid at 30.5 s
    "teleport_inside_bucket": _jump(306, spike=False),  # 305|306 both inside [30.5 s, 31 s)
    "spike_inside_bucket": _jump(306, spike=True),
    "spike_at_bucket_edge": _jump(304, spike=True),
    "gap_3s": case_gap_3s,
    "yaw_wraparound": case_yaw_wraparound,
    "schema_drift": case_schema_drift,
    "invalid_date_partition": case_invalid_date_partition,
    "non_date_partition": case_non_date_partition,
    "file_outside_date": case_file_outside_date,
    "same_partition_twice": case_same_partition_twice,
    "log_copied_to_other_date": _copied_log(incremental=False),
    "log_copied_to_other_date_incremental": _copied_log(incremental=True),
    "nan_speed": case_nan_speed,
    "non_parquet_and_markers": case_non_parquet_and_markers,
}


# ---- the harness ---------------------------------------------------------------------------------


@dataclass
class Outcome:
    states: dict[str, dict]
    n_state_rows: int
    quarantine: list[dict]
    counts: dict[str, Any]
    run: dict[str, Any]


def run_and_read(root: Path) -> Outcome:
    summary = run_states(root, threads=1)
    lake = Lake(root)
    st = lake.read("trajectory_states").to_pylist()
    q = [r for r in lake.read("quarantine").to_pylist() if r["run_id"] == summary.run_id]
    runs = [r for r in lake.read("runs").to_pylist() if r["run_id"] == summary.run_id]
    assert len(runs) == 1, runs
    return Outcome({s["state_id"]: s for s in st}, len(st), q, json.loads(runs[0]["counts"]), runs[0])


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Outcome:
    root = tmp_path_factory.mktemp("clean")
    make_base(root)
    return run_and_read(root)


def _close(a: Any, b: Any, tol: float) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y, tol) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= tol
    return a == b


def test_clean_base_lake(clean: Outcome) -> None:
    """The reference itself: exactly the SPEC §2 keyframes, with the analytic kinematics."""
    tabs = base_tables()
    want = {f"{t.column('log_id')[0].as_py()}@{k}" for t in tabs.values() for k in expected_keyframes(ts_of(t))}
    assert set(clean.states) == want
    assert clean.n_state_rows == len(want) == 104 + 164 + 104
    assert clean.quarantine == []
    assert clean.counts["rows_quarantined"] == {} and clean.counts["files_skipped"] == {}
    assert clean.run["status"] == "success"
    for s in clean.states.values():
        assert s["timestamp_us"] % STEP == 0
        assert abs(s["v"] - 10.0) < 1e-9 and abs(s["a"]) < 1e-9 and abs(s["h"]) < 1e-9
        assert _close(s["fut_xy"], [[5.0 * i, 0.0] for i in range(1, 13)], 1e-9)
        assert _close(s["past_xy"], [[-20.0 + 5.0 * i, 0.0] for i in range(4)], 1e-9)


@pytest.mark.parametrize("name", list(CASES), ids=list(CASES))
def test_bad_input(name: str, tmp_path: Path, clean: Outcome) -> None:
    root = tmp_path / "lake"
    expect = CASES[name](root)
    out = run_and_read(root)  # the run completes: no exception
    problems: list[str] = []

    # 1. quarantine: exact records (reason, source file, log, rows) and where given timestamps/dates
    got_q = Counter((r["reason"], r["source_file"], r["log_id"], r["rows"]) for r in out.quarantine)
    if expect.quarantine is None:  # only position jumps, counted by the case's own check
        assert {r["reason"] for r in out.quarantine} == {"position_jump"}, got_q
        assert 1 <= len(out.quarantine) <= 2, got_q
        assert all(r["log_id"] == "a" for r in out.quarantine), got_q
        expect_q: list[tuple] = [(r["reason"], r["source_file"], r["log_id"], r["rows"]) for r in out.quarantine]
    else:
        expect_q = list(expect.quarantine)
        if got_q != Counter(expect_q):
            problems.append(f"quarantine records: got {dict(got_q)}, expected {dict(Counter(expect_q))}")
    for reason, tss in expect.q_timestamps.items():
        got_ts = sorted((r["timestamp_us"] for r in out.quarantine if r["reason"] == reason),
                        key=lambda v: (v is None, v or 0))
        if got_ts != tss:
            problems.append(f"{reason} timestamps: got {got_ts[:5]}… ({len(got_ts)}), expected {tss[:5]}… ({len(tss)})")
    for reason, day in expect.q_dates.items():
        days = {None if r["date"] is None else r["date"].isoformat() for r in out.quarantine if r["reason"] == reason}
        if days != {day}:
            problems.append(f"{reason} dates: got {days}, expected {{{day!r}}}")
    if any(r["stage"] != "states" for r in out.quarantine):
        problems.append("quarantine stage is not 'states'")

    # 2. the run record: success, and counts matching the quarantine exactly
    if out.run["status"] != "success" or out.run["error"] is not None:
        problems.append(f"run status {out.run['status']} error {out.run['error']}")
    want_counts: dict[str, Any] = {
        "rows_quarantined": dict(Counter(r for r, *_ in expect_q if r not in FILE_REASONS)),
        "files_skipped": dict(Counter(r for r, *_ in expect_q if r in FILE_REASONS)),
        "rows_in_skipped_files": sum(n for r, _, _, n in expect_q if r in FILE_REASONS),
        "files_ignored": 0, "gaps": 0, "optional_values_nulled": 0,
        "states": sum(1 for s in out.states.values() if s["states_run_id"] == out.run["run_id"]),
    }
    want_counts.update(expect.counts)
    for k, v in want_counts.items():
        if out.counts.get(k) != v:
            problems.append(f"counts[{k!r}] = {out.counts.get(k)!r}, expected {v!r}")

    # 3. no state_id twice
    if out.n_state_rows != len(out.states):
        problems.append(f"{out.n_state_rows - len(out.states)} duplicate state_id rows in trajectory_states")

    # 4. states: the clean lake's, except exactly the keyframes the defect removes (or adds)
    want_ids = {sid for sid, s in clean.states.items() if s["log_id"] not in expect.logs}
    want_ids |= {f"{lid}@{k}" for lid, ks in expect.logs.items() for k in ks}
    missing, extra = sorted(want_ids - set(out.states)), sorted(set(out.states) - want_ids)
    if missing or extra:
        problems.append(f"states: {len(missing)} missing {missing[:4]}, {len(extra)} unexpected {extra[:4]}")
    n_diff = 0
    for sid in sorted(want_ids & set(out.states) & set(clean.states)):
        got, ref = out.states[sid], clean.states[sid]
        lid = got["log_id"]
        tol = expect.tol.get(lid, 1e-6)
        for col in COMPARED:
            if col in expect.skip.get(lid, ()):
                continue
            if not _close(got[col], ref[col], tol):
                n_diff += 1
                if n_diff <= 4:
                    problems.append(f"{sid}.{col}: {got[col]!r} != clean {ref[col]!r}")
    if n_diff > 4:
        problems.append(f"… {n_diff} differing values in all")
    if expect.check is not None:
        problems += expect.check(out.states, out.quarantine, out.counts)[:6]

    assert not problems, f"case {name}:\n  " + "\n  ".join(problems)
