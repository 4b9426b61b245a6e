"""nuScenes importer on a tiny fake dataroot (tests/importers/conftest.py)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from curation.errors import InputError
from curation.importers import ImporterError, import_nuscenes, read_prediction_split, yaw_from_quaternion
from curation.states.discover import discover, inspect_file

from tests.importers.conftest import T1, T2, T3, T3_DATE, VERSION, FakeNuScenes, qyaw

F1 = "drive_logs/date=2018-07-24/vehicle_id=n015/nuscenes-scene-0001.parquet"
F2 = "drive_logs/date=2018-08-01/vehicle_id=n008/nuscenes-scene-0002.parquet"
F3 = f"drive_logs/date={T3_DATE}/vehicle_id=n008/nuscenes-scene-0003.parquet"


def rows(lake: Path, rel: str) -> dict[str, list]:
    return pq.read_table(lake / rel).to_pydict()


def test_yaw_from_quaternion_wxyz():
    assert yaw_from_quaternion(1, 0, 0, 0) == 0.0
    assert yaw_from_quaternion(math.sqrt(0.5), 0, 0, math.sqrt(0.5)) == pytest.approx(math.pi / 2, abs=1e-15)
    assert yaw_from_quaternion(0, 0, 0, 1) == pytest.approx(math.pi, abs=1e-15)
    assert yaw_from_quaternion(*qyaw(-2.5)) == pytest.approx(-2.5, abs=1e-15)
    # a non-unit quaternion has the same yaw
    assert yaw_from_quaternion(*[2 * c for c in qyaw(0.7)]) == pytest.approx(0.7, abs=1e-15)


def test_layout_and_exact_rows(nusc: FakeNuScenes, lake: Path):
    s = import_nuscenes(nusc.root, VERSION, lake=lake)
    assert s.files == sorted(str(lake.resolve() / f) for f in (F1, F2, F3))
    assert s.dates == ["2018-07-24", "2018-08-01", T3_DATE]
    assert (s.logs, s.rows) == (3, 28 + 4 + 2)
    got = sorted(p.relative_to(lake).as_posix() for p in (lake / "drive_logs").rglob("*") if p.is_file())
    assert got == sorted([F1, F2, F3])  # no temporary files left behind

    # scene-0001: the 50 Hz CAN poses inside [first, last] ego pose (k = 0 … 27), CAN speed etc.
    r1 = rows(lake, F1)
    assert list(r1) == ["log_id", "timestamp_us", "x", "y", "yaw", "speed", "accel", "yaw_rate"]
    k = np.arange(28)
    assert r1["log_id"] == ["scene-0001"] * 28
    assert r1["timestamp_us"] == [T1 + 20_000 * int(i) for i in k]
    np.testing.assert_allclose(r1["x"], 600.0 + 0.01 * k, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r1["y"], 1640.0 + 0.002 * k, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r1["yaw"], 0.01 * k, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r1["speed"], 10.0 + 0.1 * k, rtol=0, atol=1e-12)  # vel[0]
    np.testing.assert_allclose(r1["accel"], 0.5 + 0.01 * k, rtol=0, atol=1e-12)  # accel[0]
    np.testing.assert_allclose(r1["yaw_rate"], 0.02 * k, rtol=0, atol=1e-12)  # rotation_rate[2]

    # scene-0002: ego poses (duplicate timestamp of a second sensor dropped), vehicle_monitor
    # interpolated: 36 → 72 km/h and 10 → 20 deg/s between T2 and T2 + 1 s, held after
    r2 = rows(lake, F2)
    assert list(r2) == ["log_id", "timestamp_us", "x", "y", "yaw", "speed", "yaw_rate"]
    assert r2["timestamp_us"] == [T2, T2 + 250_000, T2 + 500_000, T2 + 1_500_000]
    assert r2["x"] == [10.0, 12.0, 14.0, 18.0]
    assert r2["y"] == [20.0, 21.0, 22.0, 25.0]
    np.testing.assert_allclose(r2["yaw"], [1.0, 1.1, 1.2, 1.3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r2["speed"], [10.0, 12.5, 15.0, 20.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r2["yaw_rate"], np.radians([10.0, 12.5, 15.0, 20.0]), rtol=0, atol=1e-12)
    assert s.skipped["duplicate_timestamp"] == 1

    # scene-0003: no CAN files at all → ego poses only; partition date from the first timestamp
    r3 = rows(lake, F3)
    assert list(r3) == ["log_id", "timestamp_us", "x", "y", "yaw"]
    assert r3 == {"log_id": ["scene-0003"] * 2, "timestamp_us": [T3, T3 + 100_000], "x": [-5.0, -4.0],
                  "y": [-6.0, -6.0], "yaw": pytest.approx([-2.0, -2.1], abs=1e-12)}

    assert s.notes["missing_can_pose"] == ["scene-0002", "scene-0003"]
    assert s.notes["missing_vehicle_monitor"] == ["scene-0003"]
    assert s.notes["pose_source"] == {"can_pose": 1, "ego_pose": 1, "ego_pose+vehicle_monitor": 1}
    assert s.skipped["can_pose_outside_scene"] == 3


def test_ego_pose_rows_without_can(nusc: FakeNuScenes, lake: Path):
    s = import_nuscenes(nusc.root, VERSION, lake=lake, use_can=False)
    r1 = rows(lake, F1)
    assert list(r1) == ["log_id", "timestamp_us", "x", "y", "yaw"]
    exp = nusc.ego["scene-0001"]
    assert r1["timestamp_us"] == [e[0] for e in exp]
    assert r1["x"] == [e[1] for e in exp] and r1["y"] == [e[2] for e in exp]
    # 0, π/2, π, yaw 0.3 under 0.05 rad of pitch, −π/2
    np.testing.assert_allclose(r1["yaw"], [0.0, math.pi / 2, math.pi, 0.3, -math.pi / 2], rtol=0, atol=1e-12)
    assert "missing_can_pose" not in s.notes
    assert "speed" not in rows(lake, F2)


def test_sorted_within_file(nusc: FakeNuScenes, lake: Path):
    import_nuscenes(nusc.root, VERSION, lake=lake)
    ts = rows(lake, F1)["timestamp_us"]
    assert ts == sorted(ts) and len(set(ts)) == len(ts)


def test_lake_passes_drive_log_discovery(nusc: FakeNuScenes, lake: Path):
    import_nuscenes(nusc.root, VERSION, lake=lake)
    d = discover(lake)
    assert not d.problems
    files = [f for day in d.files.values() for f in day]
    assert len(files) == 3
    for f in files:
        assert not hasattr(inspect_file(f), "reason"), inspect_file(f)


def test_scene_filter(nusc: FakeNuScenes, lake: Path):
    s = import_nuscenes(nusc.root, VERSION, lake=lake, scenes=["scene-0002", "scene-9999", "3"])
    assert [Path(f).name for f in s.files] == ["nuscenes-scene-0002.parquet", "nuscenes-scene-0003.parquet"]
    assert s.skipped["unknown_scene"] == 1 and s.skipped_examples["unknown_scene"] == ["scene-9999"]
    assert not (lake / F1).exists()
    # by token
    s = import_nuscenes(nusc.root, VERSION, lake=lake, scenes="sc-scene-0001")
    assert s.logs == 1 and (lake / F1).exists()
    rec = json.loads((lake / "imports" / f"nuscenes_{VERSION}.json").read_text())
    assert sorted(rec["scenes"]) == ["scene-0001", "scene-0002", "scene-0003"]  # merged with the earlier run
    assert rec["last_import"]["scenes"] == ["scene-0001"]
    with pytest.raises(ImporterError, match="none of the requested scenes"):
        import_nuscenes(nusc.root, VERSION, lake=lake, scenes=["scene-4242"])


def test_idempotent_reimport(nusc: FakeNuScenes, lake: Path):
    import_nuscenes(nusc.root, VERSION, lake=lake)
    before = {p: p.read_bytes() for p in (lake / "drive_logs").rglob("*.parquet")}
    s = import_nuscenes(nusc.root, VERSION, lake=lake)
    after = {p: p.read_bytes() for p in (lake / "drive_logs").rglob("*.parquet")}
    assert sorted(before) == sorted(after) and s.removed == []
    assert all(pq.read_table(p).equals(pq.read_table(q)) for p, q in zip(sorted(before), sorted(after), strict=True))
    # a scene whose partition changes (log date fixed upstream) moves: the old file is removed
    logs = json.loads((nusc.tables / "log.json").read_text())
    logs[0]["date_captured"] = "2018-07-25"
    (nusc.tables / "log.json").write_text(json.dumps(logs))
    s = import_nuscenes(nusc.root, VERSION, lake=lake)
    assert not (lake / F1).exists() and not (lake / "drive_logs/date=2018-07-24").exists()
    assert (lake / F1.replace("07-24", "07-25")).exists()
    assert [Path(p).relative_to(lake.resolve()).as_posix() for p in s.removed] == [F1]
    assert len(list((lake / "drive_logs").rglob("*.parquet"))) == 3


def test_import_record(nusc: FakeNuScenes, lake: Path):
    s = import_nuscenes(nusc.root, VERSION, lake=lake)
    rec = json.loads(Path(s.record).read_text())
    assert Path(s.record) == (lake / "imports" / "nuscenes_v1.0-mini.json").resolve()
    assert rec["version"] == VERSION and rec["rows"] == 34
    assert rec["scenes"]["scene-0001"] == {
        "rows": 28, "date": "2018-07-24", "vehicle_id": "n015", "pose_source": "can_pose", "file": F1,
        "first_us": T1, "last_us": T1 + 27 * 20_000,
    }
    assert rec["last_import"]["missing_can_pose"] == ["scene-0002", "scene-0003"]
    assert rec["prediction_split"] is None
    d = s.to_dict()
    json.dumps(d)  # JSON-ready
    assert d["rows"] == 34 and d["logs"] == 3 and d["skipped"]["duplicate_timestamp"] == 1


def test_missing_vehicle_monitor_and_bad_can(nusc: FakeNuScenes, lake: Path):
    """Scene 419-like: CAN pose missing, no vehicle_monitor either; a corrupt CAN file is counted."""
    (nusc.root / "can_bus" / "scene-0002_vehicle_monitor.json").unlink()
    (nusc.root / "can_bus" / "scene-0001_pose.json").write_text("[{\"utime\": ")
    s = import_nuscenes(nusc.root, VERSION, lake=lake)
    assert s.logs == 3
    assert s.skipped["unreadable_can_file"] == 1
    assert "scene-0001_pose.json" in s.skipped_examples["unreadable_can_file"][0]
    assert list(rows(lake, F2)) == ["log_id", "timestamp_us", "x", "y", "yaw"]
    # scene-0001 falls back to ego poses + its vehicle_monitor (one message: held constant)
    r1 = rows(lake, F1)
    assert r1["timestamp_us"] == [e[0] for e in nusc.ego["scene-0001"]]
    assert r1["speed"] == [10.0] * 5
    assert s.notes["missing_vehicle_monitor"] == ["scene-0002", "scene-0003"]


def test_no_can_folder(nusc: FakeNuScenes, lake: Path):
    shutil.rmtree(nusc.root / "can_bus")
    s = import_nuscenes(nusc.root, VERSION, lake=lake)
    assert s.logs == 3 and "not found" in s.notes["can_bus_folder"]
    assert s.notes["missing_can_pose"] == ["scene-0001", "scene-0002", "scene-0003"]


@pytest.mark.parametrize("table", ["scene", "log", "sample", "sample_data", "ego_pose"])
def test_missing_table_is_named(nusc: FakeNuScenes, lake: Path, table: str):
    (nusc.tables / f"{table}.json").unlink()
    with pytest.raises(ImporterError, match=rf"{table}\.json missing") as exc:
        import_nuscenes(nusc.root, VERSION, lake=lake)
    assert isinstance(exc.value, InputError)
    assert exc.value.path == str(nusc.tables / f"{table}.json")
    assert not (lake / "drive_logs").exists()


def test_wrong_dataroot_or_version(nusc: FakeNuScenes, lake: Path, tmp_path: Path):
    with pytest.raises(ImporterError, match="not a folder"):
        import_nuscenes(tmp_path / "nope", VERSION, lake=lake)
    with pytest.raises(ImporterError, match=r"v1\.0-trainval.*versions found there: \['v1\.0-mini'\]"):
        import_nuscenes(nusc.root, "v1.0-trainval", lake=lake)
    with pytest.raises(ImporterError, match="lake"):
        import_nuscenes(nusc.root, VERSION)


def test_corrupt_table_is_named(nusc: FakeNuScenes, lake: Path):
    (nusc.tables / "ego_pose.json").write_text('[{"token": "x", "timestamp": ')
    with pytest.raises(ImporterError, match=r"ego_pose\.json"):
        import_nuscenes(nusc.root, VERSION, lake=lake)
    (nusc.tables / "scene.json").write_text('{"not": "a list"}')
    with pytest.raises(ImporterError, match=r"scene\.json.*not a JSON list"):
        import_nuscenes(nusc.root, VERSION, lake=lake)


def test_scene_without_poses_is_skipped(nusc: FakeNuScenes, lake: Path):
    ego = json.loads((nusc.tables / "ego_pose.json").read_text())
    ego = [e for e in ego if not e["token"].startswith("sc-scene-0003")]
    (nusc.tables / "ego_pose.json").write_text(json.dumps(ego))
    s = import_nuscenes(nusc.root, VERSION, lake=lake)
    assert s.logs == 2 and s.skipped["no_poses"] == 1 and s.skipped_examples["no_poses"] == ["scene-0003"]
    assert s.skipped["ego_pose_not_found"] == 2  # the scene's sample_data point at missing poses


def test_progress_called(nusc: FakeNuScenes, lake: Path):
    calls = []
    import_nuscenes(nusc.root, VERSION, lake=lake, progress=lambda d, t, w: calls.append((d, t, w)))
    assert calls[0] == (0, 3, "nuscenes scenes") and calls[-1] == (3, 3, "nuscenes scenes")


# ---- prediction split ----------------------------------------------------------------------------
def _write_split(nusc: FakeNuScenes) -> None:
    p = nusc.root / "maps" / "prediction" / "prediction_scenes.json"
    p.parent.mkdir(parents=True)
    p.write_text(json.dumps({"scene-0001": ["i1_s1", "i2_s1", "i1_s2"], "scene-0003": ["i9_s3"],
                             "scene-0777": ["i5_s7"]}))


def test_read_prediction_split_official_rule(nusc: FakeNuScenes):
    _write_split(nusc)
    train = [f"scene-{i:04d}" for i in range(1000, 1200)] + ["scene-0001", "scene-0002"]
    sp = read_prediction_split(nusc.root, {"train": train, "val": ["scene-0003", "scene-0005"]})
    assert sp.split_source == "given"
    # train = official train without its first 200 scenes (those are train_val), only scenes that
    # have prediction instances
    assert sp.scenes == {"train": ["scene-0001"], "train_val": [], "val": ["scene-0003"]}
    assert sp.instances == {"train": 3, "train_val": 0, "val": 1}
    assert sp.split_of("scene-0001") == "train" and sp.split_of("scene-0777") is None
    assert sp.tokens["scene-0001"] == ["i1_s1", "i2_s1", "i1_s2"]


def test_read_prediction_split_from_file_and_record(nusc: FakeNuScenes, lake: Path, tmp_path: Path):
    _write_split(nusc)
    defs = tmp_path / "splits.json"
    defs.write_text(json.dumps({"train": ["scene-0002"], "train_val": ["scene-0001"], "val": ["scene-0003"]}))
    sp = read_prediction_split(nusc.root, defs)
    assert sp.scenes == {"train": [], "train_val": ["scene-0001"], "val": ["scene-0003"]}
    s = import_nuscenes(nusc.root, VERSION, lake=lake, split_scenes=defs)
    rec = json.loads(Path(s.record).read_text())
    assert rec["scenes"]["scene-0001"]["split"] == "train_val"
    assert rec["scenes"]["scene-0001"]["prediction_instances"] == 3
    assert rec["scenes"]["scene-0002"]["split"] is None
    assert rec["prediction_split"]["instances_total"] == 5
    assert s.notes["prediction_split"]["imported_by_split"] == {"train": 0, "train_val": 1, "val": 1}


def test_read_prediction_split_without_definitions(nusc: FakeNuScenes):
    _write_split(nusc)
    try:
        import nuscenes  # noqa: F401
        pytest.skip("nuscenes-devkit installed: its official splits are used")
    except ImportError:
        pass
    sp = read_prediction_split(nusc.root)
    assert sp.split_source is None and sp.scenes == {}
    assert sorted(sp.tokens) == ["scene-0001", "scene-0003", "scene-0777"]


def test_read_prediction_split_missing(nusc: FakeNuScenes):
    with pytest.raises(ImporterError, match=r"maps/prediction/prediction_scenes\.json"):
        read_prediction_split(nusc.root)


def test_runs_record(nusc: FakeNuScenes, lake: Path, tmp_path: Path):
    from curation.lake import Lake

    s = import_nuscenes(nusc.root, VERSION, lake=lake)
    with pytest.raises(ImporterError):
        import_nuscenes(tmp_path / "nowhere", VERSION, lake=lake)
    runs = [r for r in Lake(lake).read("runs").to_pylist() if r["command"] == "import"]
    assert [r["status"] for r in runs] == ["success", "failed"]
    assert json.loads(runs[0]["counts"])["rows"] == s.rows and s.notes["run_id"] == runs[0]["run_id"]
