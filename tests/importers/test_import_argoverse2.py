"""Argoverse 2 motion-forecasting scenarios in the published layout
(``<split>/<id>/scenario_<id>.parquet``): one log per (scenario, track), exact rows and states,
object types, splits, re-import and hostile files."""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from curation.importers import ImporterError, import_argoverse2, read_splits
from curation.lake import Lake
from curation.states import run_states

from .realistic import AV2_START_NS, av2_scenario, states_by_log, straight_future, write_av2

SC1 = "0a1b2c3d-0000-4000-8000-000000000001"
SC2 = "0a1b2c3d-0000-4000-8000-000000000002"


@pytest.fixture
def av2(tmp_path: Path) -> Path:
    root = tmp_path / "av2"
    write_av2(root, "train", SC1, av2_scenario(SC1, [
        ("AV", "vehicle", 100.0, 200.0, 0.25, 12.0), ("1001", "vehicle", 150.0, 180.0, -1.0, 6.0),
        ("1002", "pedestrian", 120.0, 210.0, 2.0, 1.2)], focal="1001"))
    write_av2(root, "val", SC2, av2_scenario(SC2, [
        ("AV", "vehicle", -50.0, 10.0, math.pi, 8.0), ("77", "bus", -40.0, 0.0, 1.5, 5.0)], focal="77",
        city="pittsburgh"))
    return root


def test_exact_rows(av2: Path, tmp_path: Path):
    lake = tmp_path / "lake"
    s = import_argoverse2([av2], lake)
    assert s.logs == 5 and s.rows == 5 * 110
    t = pq.read_table(lake / "drive_logs").to_pylist()
    rows = [r for r in t if r["log_id"] == f"{SC1}/1001"]
    rows.sort(key=lambda r: r["timestamp_us"])
    assert len(rows) == 110
    for k, r in enumerate(rows):
        assert r["timestamp_us"] == round((AV2_START_NS + k * 100_000_000) / 1000)
        assert r["x"] == pytest.approx(150.0 + 0.6 * k * math.cos(-1.0))
        assert r["y"] == pytest.approx(180.0 + 0.6 * k * math.sin(-1.0))
        assert r["yaw"] == pytest.approx(-1.0) and r["speed"] == pytest.approx(6.0)
        assert (r["object_type"], r["city"], r["focal"]) == ("vehicle", "miami", True)
    # the partition is the UTC date of the scenario's start
    day = dt.datetime.fromtimestamp(AV2_START_NS / 1e9, dt.UTC).date().isoformat()
    assert s.dates == [day]


def test_states_are_exact(av2: Path, tmp_path: Path):
    lake = tmp_path / "lake"
    import_argoverse2([av2], lake)
    run_states(lake)
    st = states_by_log(lake)
    # 110 steps at 10 Hz = 10.9 s: keyframes with 2 s past and 6 s future
    for log_id, speed in ((f"{SC1}/AV", 12.0), (f"{SC2}/77", 5.0)):
        assert len(st[log_id]) in (6, 7)
        for r in st[log_id]:
            np.testing.assert_allclose(np.asarray(r["fut_xy"]), straight_future(speed), atol=1e-6)


def test_object_types_and_splits(av2: Path, tmp_path: Path):
    lake = tmp_path / "lake"
    import_argoverse2([av2], lake, object_types=["vehicle", "bus"])
    ids = set(pq.read_table(lake / "drive_logs").column("log_id").to_pylist())
    assert ids == {f"{SC1}/AV", f"{SC1}/1001", f"{SC2}/AV", f"{SC2}/77"}
    sp = {r["log_id"]: (r["split"], r["role"]) for r in read_splits(Lake(lake)).to_pylist()}
    assert sp[f"{SC1}/1001"] == ("train", "train") and sp[f"{SC2}/77"] == ("val", "test")


def test_relative_date_and_reimport(av2: Path, tmp_path: Path):
    lake = tmp_path / "lake"
    a = import_argoverse2([av2], lake, name="av2-fixture")
    b = import_argoverse2([av2], lake, date=dt.date(2024, 5, 1), name="av2-fixture")
    t = pq.read_table(lake / "drive_logs")
    assert t.num_rows == a.rows == b.rows  # replaced, not added
    assert b.dates == ["2024-05-01"]
    assert min(t.column("timestamp_us").to_pylist()) == int(dt.datetime(2024, 5, 1, tzinfo=dt.UTC).timestamp() * 1e6)
    runs = [r for r in Lake(lake).read("runs").to_pylist() if r["command"] == "import"]
    assert [r["status"] for r in runs] == ["success", "success"]


def _spoil(table: pa.Table, column: str, index: int, value) -> pa.Table:
    vals = table.column(column).to_pylist()
    vals[index] = value
    return table.set_column(table.column_names.index(column), column, pa.array(vals, table.schema.field(column).type))


def test_hostile_files(av2: Path, tmp_path: Path):
    base = pq.read_table(av2 / "train" / SC1 / f"scenario_{SC1}.parquet")
    sc3 = "0a1b2c3d-0000-4000-8000-000000000003"
    t = _spoil(base.replace_schema_metadata(None), "position_x", 5, float("nan"))
    t = t.set_column(t.column_names.index("scenario_id"), "scenario_id", pa.array([sc3] * t.num_rows))
    t = pa.concat_tables([t, t.slice(10, 1)])  # a duplicate row
    t = t.take(pa.array(np.random.default_rng(0).permutation(t.num_rows)))  # unsorted
    write_av2(av2, "train", sc3, t)
    write_av2(av2, "train", "broken", base.drop_columns(["heading"]))  # a missing column
    bad = av2 / "train" / "corrupt" / "scenario_corrupt.parquet"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"PAR1 not really")
    lake = tmp_path / "lake"
    s = import_argoverse2([av2], lake)
    assert s.skipped == {"duplicate_timestamp": 1, "missing_columns": 1, "non_finite_pose": 1, "unreadable_file": 1}
    q = Lake(lake).read("quarantine").to_pylist()
    assert {r["reason"] for r in q} == {"duplicate_timestamp", "missing_columns", "non_finite_pose", "unreadable_file"}
    assert s.logs == 5 + 3
    rows = pq.read_table(lake / "drive_logs").to_pylist()
    assert sum(1 for r in rows if r["log_id"].startswith(sc3)) == 3 * 110 - 1


def test_nothing_importable(tmp_path: Path):
    with pytest.raises(ImporterError, match="no Argoverse 2 scenario"):
        import_argoverse2([tmp_path / "nope"], tmp_path / "lake")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ImporterError, match="no scenario_"):
        import_argoverse2([tmp_path / "empty"], tmp_path / "lake")


def test_clock_outside_epoch_needs_a_date(tmp_path: Path):
    root = tmp_path / "av2"
    write_av2(root, "train", SC1, av2_scenario(SC1, [("AV", "vehicle", 0.0, 0.0, 0.0, 10.0)], focal="AV",
                                               start_ns=9_286_000_000))
    with pytest.raises(ImporterError, match="--date"):
        import_argoverse2([root], tmp_path / "lake")
    s = import_argoverse2([root], tmp_path / "lake", date=dt.date(2023, 1, 2))
    assert s.rows == 110 and s.dates == ["2023-01-02"]
