"""A tiny, schema-faithful nuScenes dataroot (devkit JSON tables + CAN bus expansion files)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import pytest

VERSION = "v1.0-mini"
T1 = 1532402927647951  # scene-0001 (log a, 2018-07-24, n015): CAN pose + vehicle_monitor
T2 = 1533151603547590  # scene-0002 (log b, 2018-08-01, n008): vehicle_monitor only
T3 = 1538984233547259  # scene-0003 (log c, no date_captured, n008): no CAN at all
# UTC date of T3 (the fallback partition date): 2018-10-08T07:37:13 UTC
T3_DATE = "2018-10-08"


def qyaw(yaw: float) -> list[float]:
    """Unit quaternion [w, x, y, z] of a pure rotation about +z."""
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def qmul(a: list[float], b: list[float]) -> list[float]:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return [w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2]


def qpitch(p: float) -> list[float]:
    return [math.cos(p / 2), 0.0, math.sin(p / 2), 0.0]


@dataclass
class FakeNuScenes:
    root: Path
    version: str
    # expected ego-pose rows per scene: list of (timestamp_us, x, y, yaw)
    ego: dict[str, list[tuple[int, float, float, float]]]

    @property
    def tables(self) -> Path:
        return self.root / self.version


def _write(path: Path, obj: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1))


def make_nuscenes(root: Path, version: str = VERSION) -> FakeNuScenes:
    logs = [
        {"token": "log-a", "logfile": "n015-2018-07-24-11-22-45+0800", "vehicle": "n015",
         "date_captured": "2018-07-24", "location": "singapore-onenorth"},
        {"token": "log-b", "logfile": "n008-2018-08-01-15-16-36-0400", "vehicle": "n008",
         "date_captured": "2018-08-01", "location": "boston-seaport"},
        {"token": "log-c", "logfile": "n008-2018-10-08", "vehicle": "n008", "location": "boston-seaport"},
    ]
    # poses per scene: (ts offset µs, x, y, rotation [w, x, y, z], expected yaw)
    poses = {
        "scene-0001": [
            (0, 600.0, 1640.0, qyaw(0.0), 0.0),
            (50_000, 600.5, 1640.0, [0.7071067811865476, 0.0, 0.0, 0.7071067811865476], math.pi / 2),
            (100_000, 601.0, 1640.1, [0.0, 0.0, 0.0, 1.0], math.pi),
            (500_000, 605.0, 1640.2, qmul(qyaw(0.3), qpitch(0.05)), 0.3),  # yaw with some pitch
            (550_000, 605.5, 1640.3, qyaw(-math.pi / 2), -math.pi / 2),
        ],
        "scene-0002": [
            (0, 10.0, 20.0, qyaw(1.0), 1.0),
            (250_000, 12.0, 21.0, qyaw(1.1), 1.1),
            (500_000, 14.0, 22.0, qyaw(1.2), 1.2),
            (1_500_000, 18.0, 25.0, qyaw(1.3), 1.3),
        ],
        "scene-0003": [
            (0, -5.0, -6.0, qyaw(-2.0), -2.0),
            (100_000, -4.0, -6.0, qyaw(-2.1), -2.1),
        ],
    }
    t0 = {"scene-0001": T1, "scene-0002": T2, "scene-0003": T3}
    scene_log = {"scene-0001": "log-a", "scene-0002": "log-b", "scene-0003": "log-c"}
    scenes, samples, sample_data, ego_pose = [], [], [], []
    for name, rows in poses.items():
        tok = f"sc-{name}"
        base = t0[name]
        # keyframes every 500 ms over the pose span
        n_samples = int((rows[-1][0]) // 500_000) + 1
        stoks = [f"{tok}-s{k}" for k in range(n_samples)]
        for k, st in enumerate(stoks):
            samples.append({"token": st, "timestamp": base + 500_000 * k, "scene_token": tok,
                            "prev": stoks[k - 1] if k else "", "next": stoks[k + 1] if k + 1 < n_samples else ""})
        scenes.append({"token": tok, "name": name, "description": "fixture", "log_token": scene_log[name],
                       "nbr_samples": n_samples, "first_sample_token": stoks[0], "last_sample_token": stoks[-1]})
        for j, (off, x, y, q, _yaw) in enumerate(rows):
            ep = f"{tok}-ep{j}"
            ego_pose.append({"token": ep, "timestamp": base + off, "rotation": q, "translation": [x, y, 0.0]})
            sample_data.append({"token": f"{tok}-sd{j}", "sample_token": stoks[min(off // 500_000, n_samples - 1)],
                                "ego_pose_token": ep, "calibrated_sensor_token": "cs-lidar",
                                "timestamp": base + off, "fileformat": "pcd", "is_key_frame": off % 500_000 == 0,
                                "height": 0, "width": 0, "filename": f"sweeps/LIDAR_TOP/{ep}.pcd.bin",
                                "prev": "", "next": ""})
    # a second sensor's sample_data + ego pose at the same timestamp as scene-0002's first pose: one row
    ego_pose.append({"token": "dup-ep", "timestamp": T2, "rotation": qyaw(1.0), "translation": [10.0, 20.0, 0.0]})
    sample_data.append({"token": "dup-sd", "sample_token": "sc-scene-0002-s0", "ego_pose_token": "dup-ep",
                        "calibrated_sensor_token": "cs-cam", "timestamp": T2, "fileformat": "jpg",
                        "is_key_frame": True, "height": 900, "width": 1600, "filename": "samples/CAM/x.jpg",
                        "prev": "", "next": ""})
    tdir = root / version
    # shuffle the record order a little: the importer must sort by time itself
    _write(tdir / "scene.json", scenes[::-1])
    _write(tdir / "log.json", logs)
    _write(tdir / "sample.json", samples[::-1])
    _write(tdir / "sample_data.json", sample_data[::-1])
    _write(tdir / "ego_pose.json", ego_pose[::-1])
    _write(tdir / "category.json", [])  # other tables exist in a real dataroot; they are not read

    can = root / "can_bus"
    # scene-0001 CAN pose: every 20 ms from T1 − 20 ms to T1 + 580 ms; the first and last two fall
    # outside the scene's ego-pose span [T1, T1 + 550 ms] and are dropped
    pose_msgs = []
    for k in range(-1, 30):
        t = T1 + 20_000 * k
        pose_msgs.append({"utime": t, "pos": [600.0 + 0.01 * k, 1640.0 + 0.002 * k, 0.0],
                          "orientation": qyaw(0.01 * k), "vel": [10.0 + 0.1 * k, 0.05, 0.0],
                          "accel": [0.5 + 0.01 * k, 0.2, 9.81], "rotation_rate": [0.001, 0.002, 0.02 * k]})
    _write(can / "scene-0001_pose.json", pose_msgs[::-1])
    _write(can / "scene-0001_vehicle_monitor.json",
           [{"utime": T1, "vehicle_speed": 36.0, "yaw_rate": 10.0, "steering": 0.0, "throttle": 0, "brake": 0}])
    # scene-0002: vehicle_monitor only (2 Hz), speed 36 → 72 km/h, yaw rate 10 → 20 deg/s over 1 s
    _write(can / "scene-0002_vehicle_monitor.json", [
        {"utime": T2 + 1_000_000, "vehicle_speed": 72.0, "yaw_rate": 20.0, "steering": 1.0},
        {"utime": T2, "vehicle_speed": 36.0, "yaw_rate": 10.0, "steering": 1.0},
    ])
    # an unrelated message type that the importer does not read
    _write(can / "scene-0002_steeranglefeedback.json", [{"utime": T2, "value": 0.1}])
    ego = {name: [(t0[name] + off, x, y, yaw) for off, x, y, _q, yaw in rows] for name, rows in poses.items()}
    return FakeNuScenes(root, version, ego)


@pytest.fixture
def nusc(tmp_path: Path) -> FakeNuScenes:
    return make_nuscenes(tmp_path / "nuscenes")
