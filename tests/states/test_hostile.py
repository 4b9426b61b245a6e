"""Hostile input of the states stage beyond the bad-input matrix: sentinel and absurd values,
symlinks, odd partition paths, a log under two vehicles, extra columns named like the reader's own.

Every case starts from the clean lake of ``test_bad_input`` (logs a, b on 2024-01-01, c on
2024-01-02) and adds ONE defect. For each: the run completes, the defect is named (quarantine
reason or run count) with exact numbers, the logs the defect does not touch keep exactly the states
of the clean lake, every state is finite and within the plausibility bounds, and every row of every
file under ``drive_logs/`` is accounted for (read, or in a file set aside with its row count).
"""

from __future__ import annotations

import json
import os
import shutil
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
from curation.states.columns import extra_key
from curation.states.config import StatesConfig
from tests.states.test_bad_input import (
    T0,
    US,
    A,
    B,
    C,
    D,
    make_base,
    put,
    straight,
    with_col,
)

F32_MAX = float(np.finfo(np.float32).max)
BOUNDS = StatesConfig()
CHECKED = ("x", "y", "yaw", "v", "a", "h", "fut_xy", "past_xy")


@dataclass
class Expect:
    #: quarantine records as (reason, source_file, rows), compared as a multiset
    quarantine: list[tuple[str, str | None, int]] = field(default_factory=list)
    #: exact values of run counts
    counts: dict[str, Any] = field(default_factory=dict)
    #: logs whose states must equal the clean lake's (ids and values)
    same: tuple[str, ...] = ("a", "b", "c")
    #: log -> the number of its states (checked when given)
    n_states: dict[str, int] = field(default_factory=dict)
    #: further assertions on (states by id, quarantine rows, counts, the clean lake's states by id)
    check: Callable[[dict[str, dict], list[dict], dict, dict[str, dict]], None] | None = None


def _states(root: Path) -> dict[str, dict]:
    return {r["state_id"]: r for r in Lake(root).read("trajectory_states").to_pylist()}


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    root = tmp_path_factory.mktemp("clean") / "lake"
    make_base(root)
    run_states(root)
    return _states(root)


def _parquet_rows(root: Path) -> int:
    """Rows of the distinct Parquet files reachable under drive_logs/ (through links, once each)."""
    seen: set[str] = set()
    total = 0
    for dirpath, _, names in os.walk(root / "drive_logs", followlinks=True):
        for n in names:
            p = Path(dirpath) / n
            real = os.path.realpath(p)
            if real in seen or not p.is_file() or not n.endswith(".parquet"):
                continue
            seen.add(real)
            try:
                with open(p, "rb") as fh:  # Python opens any OS name, pyarrow only UTF-8 ones
                    total += pq.ParquetFile(fh).metadata.num_rows
            except Exception:  # noqa: BLE001, S110 - unreadable files hold no countable rows
                pass
    return total


# ---- the cases -----------------------------------------------------------------------------------


def _sentinel(column: str, value: float) -> Callable[[Path], Expect]:
    """Log a carries the optional column ``column`` (its true value) with 31 rows of ``value``: the
    31 values are nulled and counted, and log a keeps every state."""

    def case(root: Path) -> Expect:
        tabs = make_base(root)
        t = tabs[A]
        true = {"speed": 10.0, "accel": 0.0, "yaw_rate": 0.0}[column]
        vals = np.full(t.num_rows, true)
        vals[100:131] = value
        put(root, A, with_col(t, column, vals, pa.float64()))

        def check(states: dict, q: list[dict], counts: dict, clean: dict) -> None:
            a = [s for s in states.values() if s["log_id"] == "a"]
            assert {s["state_id"] for s in a} == {k for k, s in clean.items() if s["log_id"] == "a"}

        return Expect(counts={"optional_values_nulled": 31}, same=("b", "c"), check=check)

    return case


def _absurd_pose(column: str, value: float) -> Callable[[Path], Expect]:
    """Six rows of log a with a finite but absurd pose value: quarantined, not turned into states."""

    def case(root: Path) -> Expect:
        tabs = make_base(root)
        t = tabs[A]
        vals = t.column(column).to_numpy().copy()
        vals[100:106] = value
        put(root, A, with_col(t, column, vals, pa.float64()))
        return Expect(quarantine=[("pose_out_of_range", A, 1)] * 6, same=("b", "c"))

    return case


def _outside(root: Path) -> Path:
    return root.parent / "elsewhere"


def case_symlinked_date_folder(root: Path) -> Expect:
    """The date folder of log c is a link to a folder outside the lake: read like any other."""
    make_base(root)
    real = _outside(root) / "date=2024-01-02"
    real.parent.mkdir(parents=True)
    shutil.move(str(root / "drive_logs" / "date=2024-01-02"), real)
    (root / "drive_logs" / "date=2024-01-02").symlink_to(real, target_is_directory=True)
    return Expect()


def case_symlinked_file(root: Path) -> Expect:
    make_base(root)
    real = _outside(root) / "c.parquet"
    real.parent.mkdir(parents=True)
    shutil.move(str(root / C), real)
    (root / C).symlink_to(real)
    return Expect()


def case_two_links_to_one_folder(root: Path) -> Expect:
    """A second link to log c's vehicle folder: read once, the second path set aside with a reason."""
    make_base(root)
    (root / "drive_logs" / "date=2024-01-02" / "vehicle_id=v9").symlink_to(
        root / "drive_logs" / "date=2024-01-02" / "vehicle_id=v1", target_is_directory=True)
    return Expect(quarantine=[("linked_twice", "drive_logs/date=2024-01-02/vehicle_id=v9/", 0)])


def case_link_loop(root: Path) -> Expect:
    make_base(root)
    (root / "drive_logs" / "date=2024-01-01" / "loop").symlink_to(root / "drive_logs", target_is_directory=True)
    return Expect(quarantine=[("linked_twice", "drive_logs/date=2024-01-01/loop/", 0)])


def case_dangling_symlink(root: Path) -> Expect:
    make_base(root)
    (root / D).parent.mkdir(parents=True)
    (root / D).symlink_to(root / "nowhere.parquet")
    return Expect(quarantine=[("unreadable_file", D, 0)])


def case_nested_date_partition(root: Path) -> Expect:
    """date=…/date=…: which date is meant is a guess; the file is set aside with its rows."""
    make_base(root)
    rel = "drive_logs/date=2024-01-01/date=2024-01-05/part-00000.parquet"
    t = straight("d", 30, yaw=0.0, start=T0 + 4 * US)
    put(root, rel, t)
    return Expect(quarantine=[("ambiguous_partition", rel, t.num_rows)], n_states={"d": 0})


def case_log_under_two_vehicles(root: Path) -> Expect:
    """Log a's first half under vehicle v1, its second half under v4: counted and warned about; the
    log's states are those of the clean lake, each with the vehicle of its keyframe."""
    tabs = make_base(root)
    t = tabs[A]
    put(root, A, t.slice(0, 300))
    put(root, A.replace("vehicle_id=v1", "vehicle_id=v4"), t.slice(300))

    def check(states: dict, q: list[dict], counts: dict, clean: dict) -> None:
        assert counts["logs_under_several_vehicles_examples"] == ["a"]
        a = [s for s in states.values() if s["log_id"] == "a"]
        assert {s["state_id"] for s in a} == {k for k, s in clean.items() if s["log_id"] == "a"}
        assert {s["vehicle_id"] for s in a} == {"v1", "v4"}

    return Expect(counts={"logs_under_several_vehicles": 1}, same=("b", "c"), check=check)


def _extra_named(name: str) -> Callable[[Path], Expect]:
    """Log b carries an extra column named like something the reader uses itself: read as an
    extra like any other, its value in the states' ``extra``."""

    def case(root: Path) -> Expect:
        tabs = make_base(root)
        t = tabs[B]
        put(root, B, t.append_column(name, pa.array(["tag"] * t.num_rows)))

        def check(states: dict, q: list[dict], counts: dict, clean: dict) -> None:
            b = [s for s in states.values() if s["log_id"] == "b"]
            assert {s["state_id"] for s in b} == {k for k, s in clean.items() if s["log_id"] == "b"}
            assert all(json.loads(s["extra"])[extra_key(name)] == "tag" for s in b)

        return Expect(same=("a", "c"), check=check)

    return case


def _extra_twice(name: str) -> Callable[[Path], Expect]:
    """Log b carries an extra column twice under one name: both kept, the second as ``name#2``."""

    def case(root: Path) -> Expect:
        tabs = make_base(root)
        t = tabs[B]
        arrays = [*t.columns, pa.array(["one"] * t.num_rows), pa.array(["two"] * t.num_rows)]
        put(root, B, pa.Table.from_arrays(arrays, names=[*t.column_names, name, name]))

        def check(states: dict, q: list[dict], counts: dict, clean: dict) -> None:
            b = [s for s in states.values() if s["log_id"] == "b"]
            assert {s["state_id"] for s in b} == {k for k, s in clean.items() if s["log_id"] == "b"}
            assert all(json.loads(s["extra"]) == {name: "one", f"{name}#2": "two"} for s in b)

        return Expect(same=("a", "c"), check=check)

    return case


def case_a_build_group_of_one_corrupt_file(root: Path) -> Expect:
    """The largest file (a build group of its own with two workers) has a valid footer over pages
    that do not decode: set aside, and its empty group merges with the others."""
    make_base(root)
    t = straight("d", 200, yaw=0.5, start=T0 + 2 * US, x0=5000.0)
    p = put(root, D, t, use_dictionary=False, compression="snappy")
    cc = pq.read_metadata(p).row_group(0).column(2)
    assert cc.path_in_schema == "x"
    data = bytearray(p.read_bytes())
    data[cc.data_page_offset: cc.data_page_offset + 32] = bytes(range(7, 7 + 32 * 5, 5))
    p.write_bytes(bytes(data))
    return Expect(quarantine=[("corrupt_file", D, t.num_rows)], n_states={"d": 0})


def _contract_twice(second: str) -> Callable[[Path], Expect]:
    """An extra file with the contract column ``x`` twice (as ``second``): which is meant is a guess."""

    def case(root: Path) -> Expect:
        make_base(root)
        t = straight("d", 30, yaw=0.0, start=T0 + 4 * US)
        put(root, D, pa.Table.from_arrays([*t.columns, t.column("x")], names=[*t.column_names, second]))
        return Expect(quarantine=[("duplicate_columns", D, t.num_rows)], n_states={"d": 0})

    return case


def case_file_name_not_utf8(root: Path) -> Expect:
    """A folder and a file named in another encoding (bytes 0xff, 0xfe): set aside with its rows
    and a printable name, instead of failing every run."""
    make_base(root)
    folder = os.fsencode(str(root / "drive_logs" / "date=2024-01-01")) + b"/vehicle_id=v\xff"
    os.makedirs(folder)
    t = straight("d", 30, yaw=0.0, start=T0 + 4 * US)
    with open(folder + b"/part\xfe.parquet", "wb") as fh:
        pq.write_table(t, fh)
    rel = "drive_logs/date=2024-01-01/vehicle_id=v\\xff/part\\xfe.parquet"
    return Expect(quarantine=[("undecodable_path", rel, t.num_rows)], n_states={"d": 0})


CASES: dict[str, Callable[[Path], Expect]] = {
    "speed_float32_max": _sentinel("speed", F32_MAX),
    "speed_negative_float32_max": _sentinel("speed", -F32_MAX),
    "speed_1e300": _sentinel("speed", 1e300),
    "accel_float32_max": _sentinel("accel", F32_MAX),
    "yaw_rate_float32_max": _sentinel("yaw_rate", F32_MAX),
    "yaw_rate_in_degrees": _sentinel("yaw_rate", 45.0),
    "x_float32_max": _absurd_pose("x", F32_MAX),
    "y_1e300": _absurd_pose("y", -1e300),
    "yaw_float32_max": _absurd_pose("yaw", F32_MAX),
    "symlinked_date_folder": case_symlinked_date_folder,
    "symlinked_file": case_symlinked_file,
    "two_links_to_one_folder": case_two_links_to_one_folder,
    "link_loop": case_link_loop,
    "dangling_symlink": case_dangling_symlink,
    "nested_date_partition": case_nested_date_partition,
    "log_under_two_vehicles": case_log_under_two_vehicles,
    **{f"extra_column_{n}": _extra_named(n) for n in
       ("file_row_number", "file_index", "filename", "file_rank", "extra", "Date", "LOG_ID ", "")},
    **{f"extra_column_twice_{n}": _extra_twice(n) for n in ("note", "file_row_number", "state_id")},
    "a_build_group_of_one_corrupt_file": case_a_build_group_of_one_corrupt_file,
    "file_name_not_utf8": case_file_name_not_utf8,
    "contract_column_twice": _contract_twice("x"),
    "contract_column_twice_other_case": _contract_twice("X"),
}

@pytest.mark.parametrize("name", list(CASES), ids=list(CASES))
def test_hostile_case(name: str, tmp_path: Path, clean: dict[str, dict]) -> None:
    root = tmp_path / "lake"
    expect = CASES[name](root)
    s = run_states(root, threads=2)  # two build groups where the files allow it
    states = _states(root)
    q = Lake(root).read("quarantine").to_pylist()
    counts = s.counts

    got_q = Counter((r["reason"], r["source_file"], r["rows"]) for r in q)
    assert got_q == Counter(expect.quarantine), got_q
    for k, v in expect.counts.items():
        assert counts.get(k) == v, (k, counts.get(k))
    run = next(r for r in Lake(root).read("runs").to_pylist() if r["run_id"] == s.run_id)
    assert run["status"] == "success"
    for k in expect.counts:
        assert json.loads(run["counts"])[k] == counts[k]

    for log_id in expect.same:
        want = {k: v for k, v in clean.items() if v["log_id"] == log_id}
        got = {k: v for k, v in states.items() if v["log_id"] == log_id}
        assert set(got) == set(want), log_id
        for k, w in want.items():
            assert (got[k]["date"], got[k]["vehicle_id"]) == (w["date"], w["vehicle_id"]), k
            for c in CHECKED:
                assert np.allclose(np.asarray(got[k][c], float), np.asarray(w[c], float), atol=1e-6), (k, c)
    for log_id, n in expect.n_states.items():
        assert sum(1 for v in states.values() if v["log_id"] == log_id) == n
    if expect.check is not None:
        expect.check(states, q, counts, clean)

    _assert_plausible(states)
    # every row is accounted for: read, or in a file set aside with its row count
    assert counts["rows_read"] + counts["rows_in_skipped_files"] == _parquet_rows(root)
    assert sum(counts["rows_quarantined"].values()) <= counts["rows_read"]


def _assert_plausible(states: dict[str, dict]) -> None:
    for s in states.values():
        for c in ("v", "a", "h"):
            bound = {"v": BOUNDS.speed_max_mps, "a": BOUNDS.accel_max_mps2, "h": BOUNDS.yaw_rate_max_rps}[c]
            assert np.isfinite(s[c]) and abs(s[c]) <= bound, (s["state_id"], c, s[c])
        for c in ("x", "y"):
            assert np.isfinite(s[c]) and abs(s[c]) <= BOUNDS.xy_max_m
        for c in ("fut_xy", "past_xy"):
            pts = np.asarray(s[c], dtype=np.float64)
            assert np.isfinite(pts).all() and (np.abs(pts) <= BOUNDS.speed_max_mps * 8.0).all()
