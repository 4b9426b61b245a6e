"""nuScenes tracked agents (sample_annotation → one log per instance_token) on a hand-written
dataroot in the devkit's layout: exact rows, quaternion yaw, categories, the prediction split,
the states built from them, re-import, quarantine and the runs record."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from curation.importers import ImporterError, import_nuscenes_agents, read_splits
from curation.lake import Lake
from curation.states import run_states

from .realistic import NUSC_AGENTS, SCENE_DATE, SCENE_T0, make_nuscenes_agents, states_by_log, straight_future


@pytest.fixture
def agents(tmp_path: Path):
    return make_nuscenes_agents(tmp_path / "nuscenes")


def _rows(lake: Path) -> dict[str, list[dict]]:
    t = pq.read_table(lake / "drive_logs").to_pylist()
    out: dict[str, list[dict]] = {}
    for r in sorted(t, key=lambda r: (r["log_id"], r["timestamp_us"])):
        out.setdefault(r["log_id"], []).append(r)
    return out


def test_exact_rows_yaw_and_categories(agents, tmp_path: Path):
    lake = tmp_path / "lake"
    s = import_nuscenes_agents(agents.root, agents.version, lake=lake, split_scenes=agents.splits_file)
    rows = _rows(lake)
    assert sorted(rows) == ["inst-car", "inst-parked", "inst-truck"]  # the pedestrian is not a vehicle.*
    assert s.logs == 3 and s.rows == 20 + 17 + 18
    for a in NUSC_AGENTS:
        if a.instance not in rows:
            continue
        got = rows[a.instance]
        assert len(got) == a.samples
        for k, r in enumerate(got):
            assert r["timestamp_us"] == SCENE_T0[a.scene] + 500_000 * (a.first + k)
            d = a.speed * 0.5 * k
            assert r["x"] == pytest.approx(a.x0 + d * math.cos(a.yaw), abs=1e-9)
            assert r["y"] == pytest.approx(a.y0 + d * math.sin(a.yaw), abs=1e-9)
            # the truck's quaternions carry the other sign: the same yaw
            assert r["yaw"] == pytest.approx(a.yaw, abs=1e-12)
            assert r["category"] == a.category and r["scene"] == a.scene
    # partitions by the log's date_captured
    for a in NUSC_AGENTS[:2]:
        assert (lake / "drive_logs" / f"date={SCENE_DATE[a.scene]}").is_dir()


@pytest.mark.parametrize("cats,expected", [
    (["human.*"], ["inst-ped"]),
    (None, ["inst-car", "inst-parked", "inst-ped", "inst-truck"]),
    (["vehicle.truck"], ["inst-truck"]),
], ids=["pedestrians", "all", "one-category"])
def test_category_patterns(agents, tmp_path: Path, cats, expected):
    import_nuscenes_agents(agents.root, agents.version, lake=tmp_path / "lake", categories=cats)
    assert sorted(_rows(tmp_path / "lake")) == expected


def test_states_from_agents_are_exact(agents, tmp_path: Path):
    lake = tmp_path / "lake"
    import_nuscenes_agents(agents.root, agents.version, lake=lake, split_scenes=agents.splits_file)
    run_states(lake)
    st = states_by_log(lake)
    # 20 keyframes 37 ms off the grid → 19 grid points, 4 past + 12 future: 3 states; 17 on the grid: 1
    assert {k: len(v) for k, v in st.items()} == {"inst-car": 3, "inst-truck": 1, "inst-parked": 2}
    for log_id, speed in (("inst-car", 10.0), ("inst-truck", 4.0), ("inst-parked", 0.0)):
        for r in st[log_id]:
            np.testing.assert_allclose(np.asarray(r["fut_xy"]), straight_future(speed), atol=1e-6)
            assert r["v"] == pytest.approx(speed, abs=1e-6)


def test_prediction_split_recorded(agents, tmp_path: Path):
    lake = tmp_path / "lake"
    s = import_nuscenes_agents(agents.root, agents.version, lake=lake, split_scenes=agents.splits_file)
    sp = {r["log_id"]: (r["split"], r["role"]) for r in read_splits(Lake(lake)).to_pylist()}
    assert sp == {"inst-car": ("train", "train"), "inst-truck": ("train_val", "validation"),
                  "inst-parked": ("val", "test")}
    assert s.notes["prediction_split"]["instances_by_split"] == {"train": 1, "train_val": 1, "val": 1}
    assert s.notes["prediction_split"]["challenge_instances_imported"] == 3
    rec = json.loads(Path(s.record).read_text())
    assert rec["prediction_split"]["scenes"]["val"] == ["scene-0003"]


def test_without_split_file_no_splits(agents, tmp_path: Path):
    (agents.root / "maps" / "prediction" / "prediction_scenes.json").unlink()
    s = import_nuscenes_agents(agents.root, agents.version, lake=tmp_path / "lake")
    assert read_splits(Lake(tmp_path / "lake")) is None
    assert "log-hash" in s.notes["prediction_split"]


def test_reimport_replaces_and_records_runs(agents, tmp_path: Path):
    lake = tmp_path / "lake"
    a = import_nuscenes_agents(agents.root, agents.version, lake=lake)
    b = import_nuscenes_agents(agents.root, agents.version, lake=lake)
    assert a.files == b.files
    assert pq.read_table(lake / "drive_logs").num_rows == a.rows  # not twice
    runs = Lake(lake).read("runs").to_pylist()
    imports = [r for r in runs if r["command"] == "import"]
    assert len(imports) == 2 and all(r["status"] == "success" for r in imports)
    assert json.loads(imports[-1]["counts"])["rows"] == a.rows


def _edit(path: Path, fn) -> None:
    recs = json.loads(path.read_text())
    path.write_text(json.dumps(fn(recs)))


def test_hostile_annotations_quarantined(agents, tmp_path: Path):
    ann = agents.root / agents.version / "sample_annotation.json"

    def spoil(recs):
        by_tok = {r["token"]: r for r in recs}
        by_tok["inst-car-a03"]["rotation"] = [1.0, 0.0]  # not a quaternion
        by_tok["inst-car-a05"]["translation"] = [None, 3.0, 1.0]  # no x
        dup = dict(by_tok["inst-truck-a02"], token="dup")  # the same instance annotated twice in one sample
        dup["translation"] = [0.0, 0.0, 0.0]
        return recs + [dup, dict(by_tok["inst-car-a00"], token="orphan", sample_token="no-such-sample")]
    _edit(ann, spoil)
    lake = tmp_path / "lake"
    s = import_nuscenes_agents(agents.root, agents.version, lake=lake)
    # an annotation of a sample that is not in sample.json has no time: quarantined, not dropped
    assert s.skipped == {"duplicate_timestamp": 1, "missing_pose": 2, "missing_timestamp": 1}
    q = Lake(lake).read("quarantine").to_pylist()
    assert {(r["log_id"], r["reason"], r["rows"]) for r in q} == {
        ("inst-car", "missing_pose", 2), ("inst-car", "missing_timestamp", 1),
        ("inst-truck", "duplicate_timestamp", 1)}
    rows = _rows(lake)
    assert len(rows["inst-car"]) == 18
    # the first annotation of the (instance, sample) in the file is kept; the duplicate came last
    assert rows["inst-truck"][2]["x"] != 0.0
    # a re-import of the repaired input clears the quarantine of this import
    make_nuscenes_agents(agents.root)
    import_nuscenes_agents(agents.root, agents.version, lake=lake)
    assert [r for r in Lake(lake).read("quarantine").to_pylist() if r["stage"].startswith("import:")] == []


@pytest.mark.parametrize("table", ["sample_annotation", "instance", "category", "sample"], ids=str)
def test_missing_table(agents, tmp_path: Path, table):
    (agents.root / agents.version / f"{table}.json").unlink()
    with pytest.raises(ImporterError, match=table):
        import_nuscenes_agents(agents.root, agents.version, lake=tmp_path / "lake")


def test_no_matching_category(agents, tmp_path: Path):
    with pytest.raises(ImporterError, match="no nuScenes category matches"):
        import_nuscenes_agents(agents.root, agents.version, lake=tmp_path / "lake", categories=["animal"])


def test_corrupt_table(agents, tmp_path: Path):
    (agents.root / agents.version / "sample_annotation.json").write_text('[{"token": "a", "transl')
    with pytest.raises(ImporterError, match="sample_annotation"):
        import_nuscenes_agents(agents.root, agents.version, lake=tmp_path / "lake")
    runs = Lake(tmp_path / "lake").read("runs").to_pylist()
    assert [r["status"] for r in runs] == ["failed"]
