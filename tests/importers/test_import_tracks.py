"""Tracks files → drive logs: the highD, INTERACTION and NGSIM layouts through their presets (frames
at 25 Hz, ms clocks on a given date, state-plane feet, heading from the motion), a fleet GPS dump in
lat/lon, a generic mapping, hostile files, re-import and the runs record."""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from curation.importers import ImporterError, TrackMapping, import_tracks, parse_map
from curation.lake import Lake
from curation.states import run_states

from .realistic import (
    NGSIM_T0_MS,
    highd_tracks,
    interaction_tracks,
    latlon_tracks,
    ngsim_tracks,
    states_by_log,
    straight_future,
)

DAY = dt.date(2024, 5, 1)
DAY_US = int(dt.datetime(2024, 5, 1, tzinfo=dt.UTC).timestamp() * 1_000_000)


def _rows(lake: Path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in sorted(pq.read_table(lake / "drive_logs").to_pylist(), key=lambda r: (r["log_id"], r["timestamp_us"])):
        out.setdefault(r["log_id"], []).append(r)
    return out


def test_highd_preset(tmp_path: Path):
    lake = tmp_path / "lake"
    s = import_tracks([highd_tracks(tmp_path / "01_tracks.csv")], lake, preset="highD", date=DAY)
    rows = _rows(lake)
    assert sorted(rows) == ["highD-01_tracks/1", "highD-01_tracks/2"] and s.rows == 2 * 250
    for f, r in enumerate(rows["highD-01_tracks/1"], start=1):
        assert r["timestamp_us"] == DAY_US + f * 40_000  # frame f at 25 Hz
        # the bounding box's centre, y flipped up
        assert r["x"] == pytest.approx(10.0 + 30.0 * (f - 1) / 25 + 2.25, abs=1e-4)
        assert r["y"] == pytest.approx(-(20.0 + 0.9))
        assert r["yaw"] == pytest.approx(0.0) and r["speed"] == pytest.approx(30.0)
        assert r["laneId"] == 2
    assert all(abs(r["yaw"]) == pytest.approx(math.pi) for r in rows["highD-01_tracks/2"])  # driving −x
    assert s.dates == [DAY.isoformat()]


def test_highd_needs_a_date(tmp_path: Path):
    with pytest.raises(ImporterError, match="--date"):
        import_tracks([highd_tracks(tmp_path / "01_tracks.csv")], tmp_path / "lake", preset="highD")


def test_interaction_preset_ms_clock(tmp_path: Path):
    lake = tmp_path / "lake"
    import_tracks([interaction_tracks(tmp_path / "vehicle_tracks_000.csv")], lake, preset="INTERACTION", date=DAY)
    rows = _rows(lake)
    assert sorted(rows) == ["INTERACTION-vehicle_tracks_000/1", "INTERACTION-vehicle_tracks_000/2"]
    for tid, psi, v in ((1, 0.5, 8.0), (2, -2.5, 5.0)):
        got = rows[f"INTERACTION-vehicle_tracks_000/{tid}"]
        assert len(got) == 100
        for k, r in enumerate(got):
            assert r["timestamp_us"] == DAY_US + 100_000 * (k + 1)
            assert r["yaw"] == pytest.approx(psi) and r["speed"] == pytest.approx(v, abs=1e-3)
            assert r["agent_type"] == "car"


def test_ngsim_preset_feet_and_derived_heading(tmp_path: Path):
    lake = tmp_path / "lake"
    s = import_tracks([ngsim_tracks(tmp_path / "trajectories-0750am-0805am.csv")], lake, preset="NGSIM")
    rows = _rows(lake)
    assert sorted(rows) == ["NGSIM-us-101/7", "NGSIM-us-101/9"]
    for k, r in enumerate(rows["NGSIM-us-101/7"]):
        d = 3.0 * k / math.sqrt(2)
        assert r["timestamp_us"] == (NGSIM_T0_MS + 100 * k) * 1000
        assert r["x"] == pytest.approx((6451000.0 + d) * 0.3048, abs=1e-3)
        assert r["y"] == pytest.approx((1873000.0 + d) * 0.3048, abs=1e-3)
        assert r["yaw"] == pytest.approx(math.pi / 4, abs=1e-3)  # derived from the motion: north-east
        assert r["speed"] == pytest.approx(30.0 * 0.3048)
    assert s.notes["heading_derived_rows"] == 200 and "feet" in s.notes["units"]


def test_ngsim_states_are_exact(tmp_path: Path):
    lake = tmp_path / "lake"
    import_tracks([ngsim_tracks(tmp_path / "us101.csv")], lake, preset="NGSIM")
    run_states(lake)
    st = states_by_log(lake)
    assert st["NGSIM-us-101/7"]
    for r in st["NGSIM-us-101/7"]:  # 10 s at 10 Hz along 45°: a straight future at 9.144 m/s
        np.testing.assert_allclose(np.asarray(r["fut_xy"]), straight_future(30.0 * 0.3048), atol=1e-3)


def test_latlon_projected_to_metres(tmp_path: Path):
    pytest.importorskip("pyproj")
    lake = tmp_path / "lake"
    m = TrackMapping(columns=parse_map("log_id=trip,time=t,x=lon,y=lat"), latlon=True)
    s = import_tracks([latlon_tracks(tmp_path / "gps.csv")], lake, m)
    rows = _rows(lake)["trip-1"]
    assert s.notes["projection"]["origin_lat_lon"] == [37.4, -122.1]
    assert (rows[0]["x"], rows[0]["y"]) == (pytest.approx(0.0, abs=1e-6), pytest.approx(0.0, abs=1e-6))
    steps = np.diff([r["y"] for r in rows])
    # 1 m per row north by a spherical 111 km per degree; the ellipsoid's metre differs by < 0.2 %
    np.testing.assert_allclose(steps, 1.0, rtol=2e-3)
    assert max(abs(r["x"]) for r in rows) < 1e-6
    assert all(r["yaw"] == pytest.approx(math.pi / 2, abs=1e-6) for r in rows)
    assert rows[1]["timestamp_us"] - rows[0]["timestamp_us"] == 100_000


def _generic(path: Path, rows: list[tuple[str, float, float, float]]) -> Path:
    path.write_text("id,t,px,py\n" + "".join(f"{i},{t},{x},{y}\n" for i, t, x, y in rows))
    return path


GENERIC = TrackMapping(columns=parse_map("log_id=id,time=t,x=px,y=py"), time_unit="s")
T0 = 1_700_000_000.0


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_hostile_rows(tmp_path: Path, fmt: str):
    good = [("a", T0 + 0.1 * k, 2.0 * k, 0.0) for k in range(50)]
    rows = good + [good[7]]  # a duplicate row
    rows[10] = ("a", T0 + 1.0, float("nan"), 0.0)  # a NaN position
    rows = [rows[i] for i in np.random.default_rng(1).permutation(len(rows))]  # unsorted
    src = _generic(tmp_path / "fleet.csv", rows)
    if fmt == "parquet":
        t = pa.table({"id": [r[0] for r in rows], "t": [r[1] for r in rows], "px": [r[2] for r in rows],
                      "py": [r[3] for r in rows]})
        src = tmp_path / "fleet.parquet"
        pq.write_table(t, src)
    lake = tmp_path / "lake"
    s = import_tracks([src], lake, GENERIC)
    assert s.skipped == {"duplicate_timestamp": 1, "non_finite_pose": 1}
    got = _rows(lake)["a"]
    assert len(got) == 51 - 2
    ts = [r["timestamp_us"] for r in got]
    assert ts == sorted(ts) and len(set(ts)) == 49  # written sorted, one row per timestamp
    assert all(r["x"] == pytest.approx(20.0 * (r["timestamp_us"] - T0 * 1e6) / 1e6, abs=1e-9) for r in got)
    q = Lake(lake).read("quarantine").to_pylist()
    assert {(r["reason"], r["rows"]) for r in q} == {("duplicate_timestamp", 1), ("non_finite_pose", 1)}


def test_hostile_files(tmp_path: Path):
    ok = _generic(tmp_path / "ok.csv", [("b", T0 + 0.1 * k, 1.0 * k, 0.0) for k in range(30)])
    nocol = tmp_path / "nocol.csv"
    nocol.write_text("id,t,px\nb,1,2\n")  # no py
    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"PAR1 definitely not parquet")
    lake = tmp_path / "lake"
    s = import_tracks([ok, nocol, junk], lake, GENERIC, name="fleet")
    assert s.skipped == {"missing_columns": 1, "unreadable_file": 1} and s.rows == 30
    assert "py" in s.skipped_examples["missing_columns"][0]
    reasons = {r["reason"] for r in Lake(lake).read("quarantine").to_pylist()}
    assert reasons == {"missing_columns", "unreadable_file"}
    with pytest.raises(ImporterError, match="none of the 2 tracks file"):
        import_tracks([nocol, junk], tmp_path / "lake2", GENERIC)
    with pytest.raises(ImporterError, match="no tracks file"):
        import_tracks([tmp_path / "absent.csv"], lake, GENERIC)


@pytest.mark.parametrize(("text", "match"), [
    pytest.param("log_id=id,time=t,x=px", "needs y", id="missing-field"),
    pytest.param("log_id=id,time=t,x=px,y=py,colour=c", "unknown field", id="unknown-field"),
    pytest.param("log_id=id,time=t,x=px,y=py,vx=a", "both vx and vy", id="half-velocity"),
    pytest.param("log_id=id,time", "FIELD=COLUMN", id="bad-syntax"),
])
def test_bad_mappings(text: str, match: str):
    with pytest.raises(ValueError, match=match):
        TrackMapping(columns=parse_map(text))


def test_reimport_replaces_and_records_runs(tmp_path: Path):
    src = highd_tracks(tmp_path / "02_tracks.csv", frames=60)
    lake = tmp_path / "lake"
    a = import_tracks([src], lake, preset="highD", date=DAY)
    b = import_tracks([src], lake, preset="highD", date=dt.date(2024, 5, 2))
    t = pq.read_table(lake / "drive_logs")
    assert t.num_rows == a.rows == b.rows == 120  # replaced, not added
    # the earlier partition's file is gone, and its emptied folder with it
    assert sorted({p.name for p in (lake / "drive_logs").iterdir()}) == ["date=2024-05-02"]
    runs = [r for r in Lake(lake).read("runs").to_pylist() if r["command"] == "import"]
    assert [r["status"] for r in runs] == ["success", "success"]


def test_cli_tracks_with_map(tmp_path: Path):
    from curation.cli import main

    src = _generic(tmp_path / "fleet.csv", [("c", 1000.0 * k, 1.5 * k, 0.0) for k in range(40)])
    lake = tmp_path / "lake"
    assert main(["import", "tracks", str(src), "--lake", str(lake), "--map", "log_id=id,time=t,x=px,y=py",
                 "--time-unit", "ms", "--units", "ft", "--date", "2024-05-01", "-q"]) == 0
    got = _rows(lake)["c"]
    assert [r["timestamp_us"] for r in got[:2]] == [DAY_US, DAY_US + 1_000_000]
    assert got[1]["x"] == pytest.approx(1.5 * 0.3048) and got[1]["yaw"] == pytest.approx(0.0)
    assert main(["import", "tracks", str(src), "--lake", str(lake), "-q"]) == 2  # neither --map nor --preset
