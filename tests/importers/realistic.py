"""Hand-written inputs laid out like the public datasets (tables, files and column names as
published), with values chosen so that the expected drive-log rows and trajectory-states are known
exactly: nuScenes tracked agents, Argoverse 2 scenarios, highD / INTERACTION / NGSIM tracks files."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

NUSC_VERSION = "v1.0-trainval"
#: keyframe time of the first sample of each scene (µs); scene-0001 sits 37 ms off the 500 ms grid
SCENE_T0 = {"scene-0001": 1532402927647951, "scene-0002": 1533151603500000, "scene-0003": 1538984233500000}
SCENE_DATE = {"scene-0001": "2018-07-24", "scene-0002": "2018-08-01", "scene-0003": "2018-10-08"}


def qyaw(yaw: float) -> list[float]:
    """Unit quaternion [w, x, y, z] of a rotation by ``yaw`` about +z."""
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _write(path: Path, obj: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1))


@dataclass
class Agent:
    instance: str
    category: str
    scene: str
    x0: float
    y0: float
    yaw: float
    speed: float  # m/s along yaw
    samples: int  # consecutive keyframes from the scene's first
    first: int = 0
    yaw_rate: float = 0.0  # rad/s

    def pose(self, t: float) -> tuple[float, float, float]:
        """(x, y, yaw) ``t`` seconds after the first annotation: an arc at constant speed and yaw rate."""
        if self.yaw_rate == 0.0:
            d = self.speed * t
            return self.x0 + d * math.cos(self.yaw), self.y0 + d * math.sin(self.yaw), self.yaw
        r = self.speed / self.yaw_rate
        yaw = self.yaw + self.yaw_rate * t
        return (self.x0 + r * (math.sin(yaw) - math.sin(self.yaw)),
                self.y0 - r * (math.cos(yaw) - math.cos(self.yaw)), yaw)


@dataclass
class NuscAgents:
    root: Path
    version: str
    agents: list[Agent]
    splits_file: Path
    extra: dict[str, object] = field(default_factory=dict)


NUSC_AGENTS = [
    # a car straight at 10 m/s heading 30°, 20 keyframes (9.5 s): 4 states, exactly known
    Agent("inst-car", "vehicle.car", "scene-0001", 600.0, 1640.0, math.radians(30), 10.0, 20),
    # a truck heading −135° (quaternion with w < 0 half of the cover), 17 keyframes from the 2nd
    Agent("inst-truck", "vehicle.truck", "scene-0002", 10.0, 20.0, math.radians(-135), 4.0, 17, first=1),
    # a pedestrian (left out by the default categories)
    Agent("inst-ped", "human.pedestrian.adult", "scene-0001", 610.0, 1650.0, math.pi / 2, 1.5, 20),
    # a parked car in the val scene
    Agent("inst-parked", "vehicle.car", "scene-0003", -5.0, -6.0, 3.0, 0.0, 18),
]


def make_nuscenes_agents(root: Path, version: str = NUSC_VERSION) -> NuscAgents:
    """``<root>/<version>/{sample_annotation,instance,category,sample,scene,log}.json`` and
    ``<root>/maps/prediction/prediction_scenes.json`` as the devkit lays them out, plus the
    official scene lists (devkit ``create_splits_scenes``) as a JSON file."""
    # the prediction challenge's file: scene name → "{instance_token}_{sample_token}"
    prediction = {"scene-0001": ["inst-car_scene-0001-s04", "inst-car_scene-0001-s05"],
                  "scene-0002": ["inst-truck_scene-0002-s06"], "scene-0003": ["inst-parked_scene-0003-s04"]}
    # the official scene lists with the prediction challenge's train / train_val / val named
    lists = {"train": ["scene-0001"], "train_val": ["scene-0002"], "val": ["scene-0003"]}
    return write_nuscenes_agents(root, version, NUSC_AGENTS, SCENE_T0, SCENE_DATE, prediction, lists)


def write_nuscenes_agents(root: Path, version: str, agents: list[Agent], scene_t0: dict[str, int],
                          scene_date: dict[str, str], prediction: dict[str, list[str]],
                          lists: dict[str, list[str]], samples_per_scene: int = 20) -> NuscAgents:
    """The devkit layout of ``agents`` (positions integrated along a constant yaw rate) in scenes
    of ``samples_per_scene`` keyframes at 2 Hz starting at ``scene_t0``."""
    cats = sorted({a.category for a in agents} | {"movable_object.barrier"})
    category = [{"token": f"cat-{c}", "name": c, "description": c} for c in cats]
    logs, scenes, samples = [], [], []
    n_s = samples_per_scene
    for i, (name, t0) in enumerate(scene_t0.items()):
        logs.append({"token": f"log-{i}", "logfile": f"n015-{scene_date[name]}", "vehicle": "n015",
                     "date_captured": scene_date[name], "location": "singapore-onenorth"})
        stoks = [f"{name}-s{k:02d}" for k in range(n_s)]
        for k, st in enumerate(stoks):
            samples.append({"token": st, "timestamp": t0 + 500_000 * k, "scene_token": f"sc-{name}",
                            "prev": stoks[k - 1] if k else "", "next": stoks[k + 1] if k < n_s - 1 else ""})
        scenes.append({"token": f"sc-{name}", "name": name, "description": "", "log_token": f"log-{i}",
                       "nbr_samples": n_s, "first_sample_token": stoks[0], "last_sample_token": stoks[-1]})
    instance, ann = [], []
    for a in agents:
        toks = [f"{a.instance}-a{k:02d}" for k in range(a.samples)]
        instance.append({"token": a.instance, "category_token": f"cat-{a.category}", "nbr_annotations": a.samples,
                         "first_annotation_token": toks[0], "last_annotation_token": toks[-1]})
        for k, tok in enumerate(toks):
            x, y, yaw = a.pose(0.5 * k)
            q = qyaw(yaw)
            if a.instance == "inst-truck":
                q = [-v for v in q]  # the same rotation, the other sign
            ann.append({"token": tok, "sample_token": f"{a.scene}-s{a.first + k:02d}", "instance_token": a.instance,
                        "visibility_token": "4", "attribute_tokens": [],
                        "translation": [x, y, 1.0],
                        "size": [1.9, 4.5, 1.6], "rotation": q, "prev": toks[k - 1] if k else "",
                        "next": toks[k + 1] if k + 1 < len(toks) else "", "num_lidar_pts": 10, "num_radar_pts": 1})
    tdir = root / version
    _write(tdir / "category.json", category)
    _write(tdir / "log.json", logs)
    _write(tdir / "scene.json", scenes[::-1])
    _write(tdir / "sample.json", samples[::-1])
    _write(tdir / "instance.json", instance)
    _write(tdir / "sample_annotation.json", ann[::-1])  # not in time order
    _write(root / "maps" / "prediction" / "prediction_scenes.json", prediction)
    splits = root / "splits.json"
    _write(splits, lists)
    return NuscAgents(root, version, agents, splits)


def nuscenes_agent_fleet(root: Path, scenes: int = 8, per_scene: int = 12, seed: int = 0) -> NuscAgents:
    """A larger devkit-layout dataroot for the experiment: ``scenes`` scenes of 40 keyframes
    (20 s) with ``per_scene`` vehicles each (straight drives, turns of several radii and parked cars
    at several speeds); the scenes are split train / train_val / val 4 : 2 : 2 of 8."""
    rng = np.random.default_rng(seed)
    names = [f"scene-{1000 + i:04d}" for i in range(scenes)]
    t0 = {n: 1_533_151_603_500_000 + 86_400_000_000 * i for i, n in enumerate(names)}
    dates = {n: f"2018-08-{1 + i:02d}" for i, n in enumerate(names)}
    agents = []
    for i, n in enumerate(names):
        for j in range(per_scene):
            kind = j % 4
            speed = 0.0 if kind == 3 else float(rng.uniform(3.0, 15.0))
            rate = {0: 0.0, 1: 0.15, 2: -0.3, 3: 0.0}[kind] * float(rng.uniform(0.5, 1.5))
            agents.append(Agent(f"inst-{i:02d}-{j:02d}", "vehicle.car", n, float(rng.uniform(-500, 500)),
                                float(rng.uniform(-500, 500)), float(rng.uniform(-math.pi, math.pi)), speed,
                                int(rng.integers(24, 41)), yaw_rate=rate))
    lists = {"train": names[: scenes // 2], "train_val": names[scenes // 2: 3 * scenes // 4],
             "val": names[3 * scenes // 4:]}
    prediction = {n: [f"{a.instance}_{n}-s10" for a in agents if a.scene == n] for n in names}
    return write_nuscenes_agents(root, NUSC_VERSION, agents, t0, dates, prediction, lists, samples_per_scene=40)


# ---- Argoverse 2 ---------------------------------------------------------------------------------
AV2_START_NS = 1_650_000_000_123_456_789  # 2022-04-15T05:20:00.123 UTC, in ns
AV2_STEPS = 110


def av2_scenario(scenario_id: str, tracks: list[tuple[str, str, float, float, float, float]],
                 focal: str, city: str = "miami", steps: int = AV2_STEPS,
                 start_ns: int = AV2_START_NS) -> pa.Table:
    """One scenario table with the columns of ``av2.datasets.motion_forecasting`` serialisation.

    tracks: (track_id, object_type, x0, y0, heading, speed) — straight lines at constant speed."""
    cols: dict[str, list] = {k: [] for k in (
        "observed", "track_id", "object_type", "object_category", "timestep", "position_x", "position_y",
        "heading", "velocity_x", "velocity_y")}
    for tid, otype, x0, y0, hd, v in tracks:
        for k in range(steps):
            cols["observed"].append(k < 50)
            cols["track_id"].append(tid)
            cols["object_type"].append(otype)
            cols["object_category"].append(3 if tid == focal else 1)
            cols["timestep"].append(k)
            cols["position_x"].append(x0 + v * 0.1 * k * math.cos(hd))
            cols["position_y"].append(y0 + v * 0.1 * k * math.sin(hd))
            cols["heading"].append(hd)
            cols["velocity_x"].append(v * math.cos(hd))
            cols["velocity_y"].append(v * math.sin(hd))
    n = len(cols["track_id"])
    t = pa.table({
        "observed": pa.array(cols["observed"], pa.bool_()), "track_id": pa.array(cols["track_id"], pa.string()),
        "object_type": pa.array(cols["object_type"], pa.string()),
        "object_category": pa.array(cols["object_category"], pa.int64()),
        "timestep": pa.array(cols["timestep"], pa.int64()),
        "position_x": pa.array(cols["position_x"], pa.float64()), "position_y": pa.array(cols["position_y"], pa.float64()),
        "heading": pa.array(cols["heading"], pa.float64()), "velocity_x": pa.array(cols["velocity_x"], pa.float64()),
        "velocity_y": pa.array(cols["velocity_y"], pa.float64()),
        "scenario_id": pa.array([scenario_id] * n, pa.string()),
        "start_timestamp": pa.array([start_ns] * n, pa.int64()),
        "end_timestamp": pa.array([start_ns + (steps - 1) * 100_000_000] * n, pa.int64()),
        "num_timestamps": pa.array([steps] * n, pa.int64()),
        "focal_track_id": pa.array([focal] * n, pa.string()), "city": pa.array([city] * n, pa.string()),
    })
    return t


def write_av2(root: Path, split: str, scenario_id: str, table: pa.Table) -> Path:
    """``<root>/<split>/<scenario_id>/scenario_<scenario_id>.parquet`` (the published layout)."""
    p = root / split / scenario_id / f"scenario_{scenario_id}.parquet"
    p.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, p)
    return p


# ---- tracks files --------------------------------------------------------------------------------
def highd_tracks(path: Path, frames: int = 250) -> Path:
    """highD ``XX_tracks.csv`` (levelXdata): 25 Hz frames, bounding-box upper-left x/y with y down.

    Vehicle 1 drives +x at 30 m/s (upper lanes in highD drive −x: vehicle 2 at 25 m/s)."""
    rows = ["frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,"
            "backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,"
            "leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId"]
    for vid, x0, y0, vx in ((1, 10.0, 20.0, 30.0), (2, 400.0, 8.0, -25.0)):
        for f in range(1, frames + 1):
            x = x0 + vx * (f - 1) / 25.0
            rows.append(f"{f},{vid},{x:.4f},{y0:.2f},4.5,1.8,{vx:.2f},0.00,0.00,0.00,100,100,0,0,0,0,0,0,0,0,0,0,0,0,"
                        f"{2 if vx > 0 else 5}")
    path.write_text("\n".join(rows) + "\n")
    return path


def interaction_tracks(path: Path, n: int = 100) -> Path:
    """INTERACTION ``vehicle_tracks_000.csv``: timestamp_ms from the recording's start, 10 Hz."""
    rows = ["track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"]
    for tid, x0, y0, psi, v in ((1, 1000.0, 980.0, 0.5, 8.0), (2, 1010.0, 990.0, -2.5, 5.0)):
        for k in range(n):
            rows.append(f"{tid},{k + 1},{100 * (k + 1)},car,{x0 + v * 0.1 * k * math.cos(psi):.4f},"
                        f"{y0 + v * 0.1 * k * math.sin(psi):.4f},{v * math.cos(psi):.4f},{v * math.sin(psi):.4f},"
                        f"{psi:.4f},4.5,1.8")
    path.write_text("\n".join(rows) + "\n")
    return path


NGSIM_T0_MS = 1113433135300  # 2005-04-13 23:38:55.300 UTC (US-101-like Global_Time)


def ngsim_tracks(path: Path, n: int = 100) -> Path:
    """NGSIM vehicle trajectories: Global_Time epoch ms at 10 Hz, Global_X/Y state-plane feet."""
    rows = ["Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,v_Width,"
            "v_Class,v_Vel,v_Acc,Lane_ID,Preceding,Following,Space_Headway,Time_Headway,Location"]
    for vid, gx, gy in ((7, 6451000.0, 1873000.0), (9, 6451100.0, 1873100.0)):
        for k in range(n):
            # north-east at 30 ft/s: 3 ft per 0.1 s along 45°
            d = 3.0 * k / math.sqrt(2)
            rows.append(f"{vid},{k + 1},{n},{NGSIM_T0_MS + 100 * k},0,0,{gx + d:.3f},{gy + d:.3f},15,6,2,30.00,0.00,"
                        f"1,0,0,0,0,us-101")
    path.write_text("\n".join(rows) + "\n")
    return path


def latlon_tracks(path: Path, n: int = 100, lat0: float = 37.4, lon0: float = -122.1) -> Path:
    """A fleet GPS dump: epoch seconds, lat/lon degrees, a vehicle driving north at 10 m/s."""
    rows = ["trip,t,lat,lon"]
    deg_per_m = 1.0 / 111_000.0  # close enough for the test to check the projected distances
    for k in range(n):
        rows.append(f"trip-1,{1_700_000_000 + 0.1 * k:.1f},{lat0 + 10 * 0.1 * k * deg_per_m:.9f},{lon0:.9f}")
    path.write_text("\n".join(rows) + "\n")
    return path


def states_by_log(lake: Path) -> dict[str, list[dict]]:
    from curation.lake import Lake

    t = Lake(lake).read("trajectory_states", columns=["log_id", "timestamp_us", "fut_xy", "v", "x", "y", "yaw"])
    out: dict[str, list[dict]] = {}
    for r in sorted(t.to_pylist(), key=lambda r: (r["log_id"], r["timestamp_us"])):
        out.setdefault(r["log_id"], []).append(r)
    return out


def straight_future(speed: float) -> np.ndarray:
    """(12, 2): the vehicle-frame future of a straight drive at ``speed`` m/s."""
    return np.array([[speed * 0.5 * n, 0.0] for n in range(1, 13)])
