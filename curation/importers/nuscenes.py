"""nuScenes → drive logs: one log per scene, from the ego poses or the 50 Hz CAN bus poses.

Inputs (devkit schema, all timestamps integer µs):

- ``<dataroot>/<version>/{scene,log,sample,sample_data,ego_pose}.json``;
- optional CAN bus expansion ``<dataroot>/can_bus/<scene>_pose.json`` (50 Hz: utime, pos[3] in the
  map frame, orientation [w, x, y, z], vel / accel [3] in the ego frame, rotation_rate [3]) and
  ``<dataroot>/can_bus/<scene>_vehicle_monitor.json`` (2 Hz: vehicle_speed km/h, yaw_rate deg/s);
- optional map expansion ``<dataroot>/maps/prediction/prediction_scenes.json`` (prediction split).

Rows of scene ``s`` (``log_id`` = scene name, ``vehicle_id`` = the log's vehicle, partition
``date=<log.date_captured>`` / ``vehicle_id=<vehicle>``, file ``nuscenes-<scene>.parquet``):

- with CAN ``pose`` (and ``use_can``): the CAN poses inside the scene's time span (first to last
  ego pose of the scene), with speed = vel[0], accel = accel[0], yaw_rate = rotation_rate[2];
- otherwise the scene's ego poses (all sensors' sample_data, deduplicated by timestamp), plus
  speed (km/h → m/s) and yaw_rate (deg/s → rad/s) linearly interpolated from ``vehicle_monitor``
  when that file exists (held constant before its first / after its last message).

The large tables (sample_data, ego_pose: millions of records in v1.0-trainval) are read with
DuckDB's JSON reader, column-projected, instead of ``json.load``.
"""

from __future__ import annotations

import datetime as dt
import fnmatch
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.lake import Lake, Location
from curation.progress import ProgressFn, null_progress

from ._common import (
    DriveLogWriter,
    ImporterError,
    ImportSummary,
    Timer,
    drive_table,
    now_iso,
    read_record,
    recorded_import,
    utc_date,
    write_record,
    yaw_from_quaternion,
)

__all__ = ["import_nuscenes", "import_nuscenes_agents", "read_prediction_split", "PredictionSplit", "TABLES", "FILE_PREFIX"]

TABLES = ("scene", "log", "sample", "sample_data", "ego_pose")
FILE_PREFIX = "nuscenes-"
KMH = 1.0 / 3.6
#: devkit ``nuscenes/eval/prediction/splits.py``: the first 200 official train scenes form train_val
NUM_IN_TRAIN_VAL = 200


# ---- reading the tables --------------------------------------------------------------------------
def _table_paths(dataroot: Path, version: str) -> dict[str, Path]:
    if not dataroot.is_dir():
        raise ImporterError(f"nuScenes dataroot {dataroot} is not a folder", path=dataroot)
    tdir = dataroot / version
    if not tdir.is_dir():
        found = sorted(p.name for p in dataroot.iterdir() if p.is_dir() and (p / "scene.json").is_file())
        hint = f"; versions found there: {found}" if found else " (no <version>/scene.json found there)"
        raise ImporterError(f"no nuScenes tables folder {tdir}{hint}", path=tdir)
    paths = {t: tdir / f"{t}.json" for t in TABLES}
    missing = [t for t, p in paths.items() if not p.is_file()]
    if missing:
        raise ImporterError(
            f"nuScenes table(s) {', '.join(f'{t}.json' for t in missing)} missing in {tdir}",
            path=paths[missing[0]],
        )
    return paths


def _load_json_list(path: Path, what: str) -> list[dict[str, Any]]:
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ImporterError(f"cannot read {what} {path}: {exc}", path=path) from exc
    if not isinstance(data, list) or not all(isinstance(r, dict) for r in data):
        raise ImporterError(f"{what} {path} is not a JSON list of records", path=path)
    return data


def _read_json_table(con: duckdb.DuckDBPyConnection, path: Path, columns: Mapping[str, str], sql: str) -> pa.Table:
    """Run ``sql`` with ``t`` bound to ``read_json(path)`` projected to ``columns``."""
    spec = "{" + ", ".join(f"'{k}': '{v}'" for k, v in columns.items()) + "}"
    src = f"read_json(?, format = 'array', columns = {spec})"
    try:
        return con.sql(sql.replace("{t}", src), params=[str(path)]).to_arrow_table()
    except duckdb.Error as exc:
        msg = str(exc).splitlines()[0]
        raise ImporterError(f"cannot read nuScenes table {path.name} ({path}): {msg}", path=path) from exc


def _require(records: list[dict[str, Any]], keys: Sequence[str], path: Path) -> None:
    for r in records:
        missing = [k for k in keys if k not in r]
        if missing:
            raise ImporterError(f"{path.name}: a record lacks {missing} ({path})", path=path)


@dataclass
class _ScenePoses:
    ts: np.ndarray  # int64 µs, strictly increasing
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray


def _ego_poses(con: duckdb.DuckDBPyConnection, paths: dict[str, Path], scene_names: dict[str, str],
               summary: ImportSummary) -> dict[str, _ScenePoses]:
    """The ego poses of each wanted scene, through sample_data → sample → scene."""
    samples = _read_json_table(con, paths["sample"], {"token": "VARCHAR", "scene_token": "VARCHAR"},
                               "SELECT token, scene_token FROM {t}")
    con.register("samples_t", samples)
    con.register("wanted_t", pa.table({"scene_token": pa.array(list(scene_names), pa.string())}))
    sd = _read_json_table(
        con, paths["sample_data"], {"sample_token": "VARCHAR", "ego_pose_token": "VARCHAR"},
        "SELECT DISTINCT s.scene_token, d.ego_pose_token FROM {t} d JOIN samples_t s ON s.token = d.sample_token"
        " WHERE s.scene_token IN (SELECT scene_token FROM wanted_t)",
    )
    con.register("sd_t", sd)
    poses = _read_json_table(
        con, paths["ego_pose"],
        {"token": "VARCHAR", "timestamp": "BIGINT", "translation": "DOUBLE[]", "rotation": "DOUBLE[]"},
        "SELECT d.scene_token, e.token AS pose_token, e.timestamp AS ts,"
        " e.translation[1] AS x, e.translation[2] AS y,"
        " e.rotation[1] AS qw, e.rotation[2] AS qx, e.rotation[3] AS qy, e.rotation[4] AS qz,"
        " len(e.rotation) AS nq"
        " FROM sd_t d LEFT JOIN {t} e ON e.token = d.ego_pose_token"
        " ORDER BY d.scene_token, e.timestamp, e.token",
    )
    for name in ("sd_t", "samples_t", "wanted_t"):
        con.unregister(name)
    cols = {c: poses.column(c).to_numpy(zero_copy_only=False) for c in poses.column_names}
    n_missing = int(np.sum(pc.is_null(poses.column("pose_token")).to_numpy(zero_copy_only=False)))
    summary.skip("ego_pose_not_found", None, n_missing)
    out: dict[str, _ScenePoses] = {}
    scene = cols["scene_token"]
    if len(scene) == 0:
        return out
    starts = np.flatnonzero(np.r_[True, scene[1:] != scene[:-1]])
    ends = np.r_[starts[1:], len(scene)]
    for a, b in zip(starts, ends, strict=True):
        s = slice(a, b)
        ok = ~pc.is_null(poses.column("pose_token").slice(a, b - a)).to_numpy(zero_copy_only=False)
        vals = {k: np.asarray(cols[k][s], dtype=np.float64) for k in ("ts", "x", "y", "qw", "qx", "qy", "qz", "nq")}
        ok &= np.isfinite(vals["ts"])
        good = ok & (vals["nq"] == 4)
        for k in ("x", "y", "qw", "qx", "qy", "qz"):
            good &= np.isfinite(vals[k])
        summary.skip("bad_ego_pose", scene_names.get(str(scene[a])), int(np.sum(ok & ~good)))
        ts = np.asarray(cols["ts"][s][good], dtype=np.int64)
        if ts.size == 0:
            continue
        keep = np.r_[True, ts[1:] != ts[:-1]]  # sorted by timestamp: keep the first of equal ones
        summary.skip("duplicate_timestamp", scene_names.get(str(scene[a])), int(np.sum(~keep)))
        g = {k: vals[k][good][keep] for k in ("x", "y", "qw", "qx", "qy", "qz")}
        out[str(scene[a])] = _ScenePoses(
            ts[keep], g["x"], g["y"], np.asarray(yaw_from_quaternion(g["qw"], g["qx"], g["qy"], g["qz"]))
        )
    return out


# ---- CAN bus -------------------------------------------------------------------------------------
def _read_can(path: Path, summary: ImportSummary, scene: str) -> list[dict[str, Any]] | None:
    """The message list of a CAN bus file; None when missing, unreadable or empty (counted)."""
    if not path.is_file():
        return None
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, ValueError) as exc:
        summary.skip("unreadable_can_file", f"{path.name}: {str(exc)[:200]}")
        return None
    if not isinstance(data, list) or not data:
        summary.skip("empty_can_file", path.name)
        return None
    return data


def _vec(msgs: list[dict[str, Any]], key: str, n: int) -> np.ndarray:
    out = np.full((len(msgs), n), np.nan)
    for i, m in enumerate(msgs):
        v = m.get(key)
        if isinstance(v, list | tuple) and len(v) >= n:
            try:
                out[i] = [float(c) for c in v[:n]]
            except (TypeError, ValueError):
                pass
        elif n == 1 and isinstance(v, int | float) and not isinstance(v, bool):
            out[i, 0] = float(v)
    return out


def _utime(msgs: list[dict[str, Any]]) -> np.ndarray:
    out = np.full(len(msgs), -1, dtype=np.int64)
    for i, m in enumerate(msgs):
        u = m.get("utime")
        if isinstance(u, int | float) and not isinstance(u, bool) and math.isfinite(u):
            out[i] = int(u)
    return out


def _sorted_unique(ts: np.ndarray, good: np.ndarray) -> np.ndarray:
    """Indices of the good messages, time-sorted, first of equal utimes kept."""
    idx = np.flatnonzero(good)
    idx = idx[np.argsort(ts[idx], kind="stable")]
    if idx.size:
        idx = idx[np.r_[True, ts[idx][1:] != ts[idx][:-1]]]
    return idx


def _can_pose_rows(msgs: list[dict[str, Any]], span: tuple[int, int] | None, summary: ImportSummary,
                   scene: str) -> dict[str, np.ndarray] | None:
    ts = _utime(msgs)
    pos, q = _vec(msgs, "pos", 2), _vec(msgs, "orientation", 4)
    vel, acc, rr = _vec(msgs, "vel", 1)[:, 0], _vec(msgs, "accel", 1)[:, 0], _vec(msgs, "rotation_rate", 3)[:, 2]
    good = (ts >= 0) & np.isfinite(pos).all(1) & np.isfinite(q).all(1) & np.isfinite(vel) & np.isfinite(acc) \
        & np.isfinite(rr)
    summary.skip("bad_can_pose", scene, int(np.sum(~good)))
    idx = _sorted_unique(ts, good)
    if span is not None:
        inside = (ts[idx] >= span[0]) & (ts[idx] <= span[1])
        summary.skip("can_pose_outside_scene", None, int(np.sum(~inside)))
        idx = idx[inside]
    if idx.size == 0:
        return None
    return {
        "timestamp_us": ts[idx],
        "x": pos[idx, 0], "y": pos[idx, 1],
        "yaw": np.asarray(yaw_from_quaternion(q[idx, 0], q[idx, 1], q[idx, 2], q[idx, 3])),
        "speed": vel[idx], "accel": acc[idx], "yaw_rate": rr[idx],
    }


def _monitor_series(msgs: list[dict[str, Any]], summary: ImportSummary, scene: str
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    ts = _utime(msgs)
    v, w = _vec(msgs, "vehicle_speed", 1)[:, 0], _vec(msgs, "yaw_rate", 1)[:, 0]
    good = (ts >= 0) & np.isfinite(v) & np.isfinite(w)
    summary.skip("bad_vehicle_monitor", scene, int(np.sum(~good)))
    idx = _sorted_unique(ts, good)
    if idx.size == 0:
        return None
    return ts[idx], v[idx] * KMH, np.radians(w[idx])


# ---- prediction split ----------------------------------------------------------------------------
@dataclass
class PredictionSplit:
    """The nuScenes prediction challenge split (``maps/prediction/prediction_scenes.json``).

    tokens: scene name → its ``"{instance_token}_{sample_token}"`` strings (the raw file).
    scenes: split name → scene names with prediction instances, in official order, for the splits
    known (``train`` = official train[200:], ``train_val`` = train[:200], ``val``, ``mini_train``,
    ``mini_val``); empty when no split definition was available (see :func:`read_prediction_split`).
    instances: split name → number of prediction instances. split_source: where the split
    definition came from (``"nuscenes-devkit"``, ``"given"``) or None.
    """

    path: str
    tokens: dict[str, list[str]]
    scenes: dict[str, list[str]] = field(default_factory=dict)
    instances: dict[str, int] = field(default_factory=dict)
    split_source: str | None = None

    def split_of(self, scene: str) -> str | None:
        """``train`` / ``train_val`` / ``val`` (or a mini split) of a scene; None if in none."""
        for name in ("train", "train_val", "val", "mini_train", "mini_val"):
            if scene in self.scenes.get(name, ()):
                return name
        return None

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "scenes_with_instances": len(self.tokens),
            "instances_total": int(sum(len(v) for v in self.tokens.values())),
            "split_source": self.split_source,
            "scenes": {k: list(v) for k, v in self.scenes.items()},
            "instances": dict(self.instances),
        }


def _official_splits() -> dict[str, list[str]] | None:
    try:
        from nuscenes.utils.splits import create_splits_scenes  # type: ignore[import-not-found]
    except Exception:  # noqa: BLE001 - the devkit is optional
        return None
    return {k: list(v) for k, v in create_splits_scenes().items()}


def read_prediction_split(
    dataroot: str | os.PathLike[str],
    split_scenes: Mapping[str, Sequence[str]] | str | os.PathLike[str] | None = None,
) -> PredictionSplit:
    """Read ``<dataroot>/maps/prediction/prediction_scenes.json`` and assign its scenes to splits.

    The file maps scene names to instance/sample tokens; which scene is in the official train or
    val split comes from ``split_scenes`` (a mapping or a JSON file of split name → scene names,
    e.g. the devkit's ``create_splits_scenes()`` dumped to JSON) or, when not given, from the
    nuScenes devkit if it is installed. As in the devkit's prediction ``splits.py``, ``train``
    is the official train list without its first 200 scenes, which form ``train_val`` (unless the
    mapping gives ``train_val`` itself). Without either, ``scenes`` is empty and only the tokens
    are returned.
    """
    path = Path(dataroot) / "maps" / "prediction" / "prediction_scenes.json"
    if not path.is_file():
        raise ImporterError(f"no prediction split file {path} (nuScenes map expansion)", path=path)
    try:
        with open(path, encoding="utf-8") as fh:
            raw = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ImporterError(f"cannot read {path}: {exc}", path=path) from exc
    if not isinstance(raw, dict) or not all(isinstance(v, list) for v in raw.values()):
        raise ImporterError(f"{path} is not a JSON object of scene name → list of tokens", path=path)
    tokens = {str(k): [str(t) for t in v] for k, v in raw.items()}
    source: str | None
    if split_scenes is None:
        defs, source = _official_splits(), "nuscenes-devkit"
        if defs is None:
            source = None
    else:
        if isinstance(split_scenes, str | os.PathLike):
            try:
                with open(split_scenes, encoding="utf-8") as fh:
                    split_scenes = json.load(fh)
            except (OSError, ValueError) as exc:
                raise ImporterError(f"cannot read split definitions {split_scenes}: {exc}",
                                    path=str(split_scenes)) from exc
        if not isinstance(split_scenes, Mapping):
            raise ImporterError("split definitions must map split name → list of scene names")
        defs, source = {str(k): [str(s) for s in v] for k, v in split_scenes.items()}, "given"
    out = PredictionSplit(str(path), tokens, split_source=source)
    if defs:
        named: dict[str, list[str]] = {}
        if "train" in defs:
            if "train_val" in defs:
                named["train"], named["train_val"] = list(defs["train"]), list(defs["train_val"])
            else:
                named["train"] = list(defs["train"][NUM_IN_TRAIN_VAL:])
                named["train_val"] = list(defs["train"][:NUM_IN_TRAIN_VAL])
        for k in ("val", "mini_train", "mini_val"):
            if k in defs:
                named[k] = list(defs[k])
        for k, names in named.items():
            out.scenes[k] = [s for s in names if s in tokens]
            out.instances[k] = int(sum(len(tokens[s]) for s in out.scenes[k]))
    return out


# ---- the importer --------------------------------------------------------------------------------
def _parse_date(value: Any) -> dt.date | None:
    if not isinstance(value, str):
        return None
    try:
        return dt.date.fromisoformat(value.strip()[:10])
    except ValueError:
        return None


def _select_scenes(scene_recs: list[dict[str, Any]], scenes: Iterable[str] | None,
                   summary: ImportSummary) -> list[dict[str, Any]]:
    if scenes is None:
        return sorted(scene_recs, key=lambda r: str(r["name"]))
    if isinstance(scenes, str):
        scenes = [scenes]
    by_name = {str(r["name"]): r for r in scene_recs}
    by_token = {str(r["token"]): r for r in scene_recs}
    chosen: dict[str, dict[str, Any]] = {}
    for s in scenes:
        key = str(s).strip()
        if key.isdigit():
            key = f"scene-{int(key):04d}"
        rec = by_name.get(key) or by_token.get(key)
        if rec is None:
            summary.skip("unknown_scene", key)
        else:
            chosen[str(rec["name"])] = rec
    if not chosen:
        raise ImporterError(f"none of the requested scenes are in this nuScenes version "
                            f"(asked for {list(summary.skipped_examples.get('unknown_scene', []))}...)")
    return [chosen[k] for k in sorted(chosen)]


def import_nuscenes(
    dataroot: str | os.PathLike[str],
    version: str = "v1.0-trainval",
    lake: str | os.PathLike[str] | None = None,
    scenes: Iterable[str] | None = None,
    use_can: bool = True,
    progress: ProgressFn | None = None,
    *,
    split_scenes: Mapping[str, Sequence[str]] | str | os.PathLike[str] | None = None,
) -> ImportSummary:
    """Import nuScenes scenes as drive logs into ``lake`` (see the module docstring for the mapping).

    scenes: scene names (``"scene-0061"``), scene tokens or scene numbers; default all. Unknown ones
    are skipped (``skipped["unknown_scene"]``); none known is an error. use_can: use the CAN bus
    expansion when it is there. split_scenes: passed to :func:`read_prediction_split` when the map
    expansion's prediction split file exists.

    Writes ``<lake>/drive_logs/date=<date>/vehicle_id=<vehicle>/nuscenes-<scene>.parquet`` per scene
    and the record ``<lake>/imports/nuscenes_<version>.json`` (merged with an earlier one: scenes
    imported before and not now stay listed). Re-importing a scene replaces its file.
    """
    if lake is None:
        raise ImporterError("import_nuscenes needs lake=<folder>")
    scenes = list(scenes) if scenes is not None else None
    params = {"dataroot": str(dataroot), "version": version, "scenes": sorted(scenes) if scenes else None,
              "use_can": use_can}
    return recorded_import(lake, "nuscenes", params, lambda: _import_nuscenes(
        dataroot, version, lake, scenes, use_can, progress, split_scenes=split_scenes))


def _import_nuscenes(
    dataroot: str | os.PathLike[str],
    version: str = "v1.0-trainval",
    lake: str | os.PathLike[str] | None = None,
    scenes: Iterable[str] | None = None,
    use_can: bool = True,
    progress: ProgressFn | None = None,
    *,
    split_scenes: Mapping[str, Sequence[str]] | str | os.PathLike[str] | None = None,
) -> ImportSummary:
    """Read the tables, write one drive log per scene, then the notes and the import record."""
    if lake is None:
        raise ImporterError("import_nuscenes needs lake=<folder>")
    timer = Timer()
    progress = progress or null_progress
    root = Path(dataroot).expanduser().resolve()
    paths = _table_paths(root, version)
    summary = ImportSummary(source="nuscenes", lake=Lake(lake).url)
    chosen, logs = _read_scenes(paths, scenes, summary)

    con = duckdb.connect()
    try:
        poses = _ego_poses(con, paths, {str(r["token"]): str(r["name"]) for r in chosen}, summary)
    finally:
        con.close()

    can_dir = root / "can_bus"
    if use_can and not can_dir.is_dir():
        summary.notes["can_bus_folder"] = f"not found: {can_dir}"
    done = _write_scenes(lake, chosen, logs, poses, can_dir if use_can else None, summary, progress)
    _note_scenes(summary, done, version, use_can)
    split = _prediction_split(root, split_scenes, done.scene_info, summary)
    summary.record = str(_write_import_record(lake, root, version, use_can, done, split, summary))
    summary.seconds = timer()
    return summary


def _read_scenes(paths: dict[str, Path], scenes: Iterable[str] | None, summary: ImportSummary
                 ) -> tuple[list[dict[str, Any]], dict[str, dict[str, Any]]]:
    """(the chosen scene records, sorted by name; the log records by token)."""
    scene_recs = _load_json_list(paths["scene"], "nuScenes table scene.json")
    _require(scene_recs, ("token", "name", "log_token"), paths["scene"])
    log_recs = _load_json_list(paths["log"], "nuScenes table log.json")
    _require(log_recs, ("token",), paths["log"])
    logs = {str(r["token"]): r for r in log_recs}
    return _select_scenes(scene_recs, scenes, summary), logs


@dataclass
class _WrittenScenes:
    """What the scene loop wrote: per scene its entry in the import record and its pose source,
    the dates written, and the scenes whose CAN bus files are missing."""

    scene_info: dict[str, dict[str, Any]] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    dates: set[str] = field(default_factory=set)
    missing_pose: list[str] = field(default_factory=list)
    missing_monitor: list[str] = field(default_factory=list)


def _write_scenes(lake: str | os.PathLike[str], chosen: list[dict[str, Any]], logs: dict[str, dict[str, Any]],
                  poses: dict[str, _ScenePoses], can_dir: Path | None, summary: ImportSummary,
                  progress: ProgressFn) -> _WrittenScenes:
    """One drive-log file per chosen scene that has poses; then the files of earlier imports that
    were not rewritten are removed. can_dir: the CAN bus folder, None to ignore the CAN bus."""
    writer = DriveLogWriter(lake, FILE_PREFIX)
    done = _WrittenScenes()
    progress(0, len(chosen), "nuscenes scenes")
    for i, rec in enumerate(chosen):
        name = str(rec["name"])
        cols, source = _scene_columns(name, poses.get(str(rec["token"])), can_dir, summary, done)
        if cols is None:
            summary.skip("no_poses", name)
            progress(i + 1, len(chosen), "nuscenes scenes")
            continue
        log = logs.get(str(rec["log_token"]))
        if log is None:
            summary.skip("log_not_found", name)  # counted; the scene is still imported
            log = {}
        vehicle = str(log.get("vehicle") or "unknown")
        day = _parse_date(log.get("date_captured")) or utc_date(int(cols["timestamp_us"][0]))
        n = len(cols["timestamp_us"])
        cols["log_id"] = pa.array([name] * n, pa.string())
        table = drive_table(cols)
        path = writer.write(day, f"{FILE_PREFIX}{name}.parquet", table, vehicle=vehicle)
        summary.rows += n
        summary.logs += 1
        summary.files.append(str(path))
        done.dates.add(day.isoformat())
        done.sources[name] = source
        done.scene_info[name] = {
            "rows": n, "date": day.isoformat(), "vehicle_id": vehicle, "pose_source": source,
            "file": writer.store.relative(path),
            "first_us": int(table.column("timestamp_us")[0].as_py()),
            "last_us": int(table.column("timestamp_us")[-1].as_py()),
        }
        progress(i + 1, len(chosen), "nuscenes scenes")
    summary.removed = [str(p) for p in writer.remove_stale()]
    return done


def _scene_columns(name: str, ego: _ScenePoses | None, can_dir: Path | None, summary: ImportSummary,
                   done: _WrittenScenes) -> tuple[dict[str, Any] | None, str]:
    """(the drive-log columns of a scene, their pose source): the CAN poses inside the scene's
    span when there are any, else its ego poses (with the vehicle monitor's speed and yaw rate
    when that file is there); None when it has neither. Missing CAN files are listed in ``done``."""
    span = (int(ego.ts[0]), int(ego.ts[-1])) if ego is not None else None
    cols: dict[str, Any] | None = None
    source = "ego_pose"
    if can_dir is not None:
        pose_msgs = _read_can(can_dir / f"{name}_pose.json", summary, name)
        if pose_msgs is not None:
            cols = _can_pose_rows(pose_msgs, span, summary, name)
            if cols is not None:
                source = "can_pose"
        if pose_msgs is None:
            done.missing_pose.append(name)
        monitor_path = can_dir / f"{name}_vehicle_monitor.json"
        if not monitor_path.is_file():
            done.missing_monitor.append(name)
        if cols is None and ego is not None:
            mon = _read_can(monitor_path, summary, name)
            series = _monitor_series(mon, summary, name) if mon is not None else None
            cols = {"timestamp_us": ego.ts, "x": ego.x, "y": ego.y, "yaw": ego.yaw}
            if series is not None:
                t, v, w = series
                tq = ego.ts.astype(np.float64)
                cols["speed"] = np.interp(tq, t.astype(np.float64), v)
                cols["yaw_rate"] = np.interp(tq, t.astype(np.float64), w)
                source = "ego_pose+vehicle_monitor"
    if cols is None and ego is not None:
        cols = {"timestamp_us": ego.ts, "x": ego.x, "y": ego.y, "yaw": ego.yaw}
    return cols, source


def _note_scenes(summary: ImportSummary, done: _WrittenScenes, version: str, use_can: bool) -> None:
    summary.files.sort()
    summary.dates = sorted(done.dates)
    summary.notes["version"] = version
    summary.notes["pose_source"] = {k: sum(1 for v in done.sources.values() if v == k)
                                    for k in sorted(set(done.sources.values()))}
    if use_can:
        summary.notes["missing_can_pose"] = done.missing_pose
        summary.notes["missing_vehicle_monitor"] = done.missing_monitor


def _prediction_split(root: Path, split_scenes: Mapping[str, Sequence[str]] | str | os.PathLike[str] | None,
                      scene_info: dict[str, dict[str, Any]], summary: ImportSummary) -> PredictionSplit | None:
    """The prediction split when the map expansion has one (unreadable: counted, None); each
    imported scene's entry gets its split and number of prediction instances."""
    split: PredictionSplit | None = None
    split_file = root / "maps" / "prediction" / "prediction_scenes.json"
    if split_file.is_file():
        try:
            split = read_prediction_split(root, split_scenes)
        except ImporterError as exc:
            summary.skip("unreadable_prediction_split", str(exc))
    if split is not None:
        for name, info in scene_info.items():
            info["split"] = split.split_of(name)
            info["prediction_instances"] = len(split.tokens.get(name, ()))
        summary.notes["prediction_split"] = {
            "split_source": split.split_source,
            "imported_by_split": {k: sum(1 for s in v if s in scene_info) for k, v in split.scenes.items()},
        }
    return split


def _write_import_record(lake: str | os.PathLike[str], root: Path, version: str, use_can: bool,
                         done: _WrittenScenes, split: PredictionSplit | None, summary: ImportSummary) -> Location:
    """``imports/nuscenes_<version>.json``, merged with the earlier record: scenes imported before
    and not now stay listed."""
    record_name = f"nuscenes_{version}"
    old = read_record(lake, record_name) or {}
    merged = dict(old.get("scenes", {})) if isinstance(old.get("scenes"), dict) else {}
    merged.update(done.scene_info)
    record = {
        "source": "nuscenes", "version": version, "dataroot": str(root), "imported_at": now_iso(),
        "use_can": bool(use_can), "scenes": dict(sorted(merged.items())),
        "rows": int(sum(int(v.get("rows", 0)) for v in merged.values())),
        "last_import": {"scenes": sorted(done.scene_info), "rows": summary.rows,
                        "skipped": dict(sorted(summary.skipped.items())),
                        "missing_can_pose": sorted(done.missing_pose) if use_can else None,
                        "missing_vehicle_monitor": sorted(done.missing_monitor) if use_can else None},
        "prediction_split": split.to_dict() if split is not None else None,
    }
    return write_record(lake, record_name, record)


# ---- tracked agents (sample_annotation) ------------------------------------------------------------
AGENT_TABLES = ("sample_annotation", "instance", "category", "sample", "scene", "log")
AGENTS_PREFIX = "nuscenes-agents-"
#: the experiment's role of each prediction-challenge split (train / validation / test)
SPLIT_ROLES = {"train": "train", "train_val": "validation", "val": "test", "mini_train": "train", "mini_val": "test"}
DEFAULT_CATEGORIES = ("vehicle.*",)


def _agent_paths(dataroot: Path, version: str) -> dict[str, Path]:
    if not dataroot.is_dir():
        raise ImporterError(f"nuScenes dataroot {dataroot} is not a folder", path=dataroot)
    tdir = dataroot / version
    if not tdir.is_dir():
        raise ImporterError(f"no nuScenes tables folder {tdir}", path=tdir)
    paths = {t: tdir / f"{t}.json" for t in AGENT_TABLES}
    missing = [t for t, p in paths.items() if not p.is_file()]
    if missing:
        raise ImporterError(f"nuScenes table(s) {', '.join(f'{t}.json' for t in missing)} missing in {tdir} "
                            "(the agents import reads sample_annotation, instance, category, sample, scene, log)",
                            path=paths[missing[0]])
    return paths


def _agent_lookups(paths: Mapping[str, Path], categories: Sequence[str]) -> Any:
    """A batch function: rows (log_id = instance token, _sample, x, y, yaw) of the wanted categories
    with their sample's timestamp, scene and log date and the instance's category; rows of other
    categories dropped; an unknown sample leaves the timestamp NULL (quarantined as missing)."""
    con = duckdb.connect(":memory:")
    try:
        smp = _read_json_table(con, paths["sample"], {"token": "VARCHAR", "timestamp": "BIGINT",
                                                      "scene_token": "VARCHAR"}, "SELECT * FROM {t}")
        scn = _read_json_table(con, paths["scene"], {"token": "VARCHAR", "name": "VARCHAR", "log_token": "VARCHAR"},
                               "SELECT * FROM {t}")
        lg = _read_json_table(con, paths["log"], {"token": "VARCHAR", "date_captured": "VARCHAR"},
                              "SELECT * FROM {t}")
        ins = _read_json_table(con, paths["instance"], {"token": "VARCHAR", "category_token": "VARCHAR"},
                               "SELECT * FROM {t}")
        cat = _read_json_table(con, paths["category"], {"token": "VARCHAR", "name": "VARCHAR"}, "SELECT * FROM {t}")
        samples = con.sql(
            "SELECT s.token, s.timestamp, sc.name AS scene, TRY_CAST(l.date_captured AS DATE) AS date FROM smp s"
            " LEFT JOIN scn sc ON sc.token = s.scene_token LEFT JOIN lg l ON l.token = sc.log_token").to_arrow_table()
        instances = con.sql("SELECT i.token, c.name AS category FROM ins i JOIN cat c ON c.token = i.category_token"
                            " WHERE list_contains(?::VARCHAR[], i.category_token)",
                            params=[list(categories)]).to_arrow_table()
    finally:
        con.close()
    del smp, scn, lg, ins, cat
    s_tok, i_tok = samples.column("token").combine_chunks(), instances.column("token").combine_chunks()

    def resolve(t: pa.Table) -> pa.Table:
        ii = pc.index_in(t.column("log_id"), value_set=i_tok)
        keep = pc.is_valid(ii)
        t, ii = t.filter(keep), ii.filter(keep)
        si = pc.index_in(t.column("_sample"), value_set=s_tok)
        cols = {"log_id": t.column("log_id"), "timestamp_us": samples.column("timestamp").take(si),
                "x": t.column("x"), "y": t.column("y"), "yaw": t.column("yaw"),
                "category": instances.column("category").take(ii),
                "scene": samples.column("scene").take(si), "_date": samples.column("date").take(si)}
        # the writer's own columns (the bucket) pass through
        cols |= {c: t.column(c) for c in t.column_names if c not in cols and c != "_sample"}
        return pa.table(cols)
    return resolve


def _json_src(columns: Mapping[str, str]) -> str:
    spec = "{" + ", ".join(f"'{k}': '{v}'" for k, v in columns.items()) + "}"
    return f"read_json(?, format = 'array', columns = {spec})"


def import_nuscenes_agents(
    dataroot: str | os.PathLike[str],
    version: str = "v1.0-trainval",
    lake: str | os.PathLike[str] | None = None,
    categories: Sequence[str] | None = DEFAULT_CATEGORIES,
    progress: ProgressFn | None = None,
    *,
    split_scenes: Mapping[str, Sequence[str]] | str | os.PathLike[str] | None = None,
) -> ImportSummary:
    """Import the tracked agents of nuScenes: one drive log per ``instance_token``.

    Rows are the instance's ``sample_annotation`` records: ``translation[0:2]`` → x, y (m, global
    map frame), ``rotation`` [w, x, y, z] → yaw, the annotated sample's ``timestamp`` (µs) → the
    time (keyframes, 2 Hz: the states need no interpolation). categories: ``fnmatch`` patterns of
    category names (default ``vehicle.*``; None = all). Extra columns ``category`` and ``scene``;
    partition ``date=<log.date_captured>``; files ``nuscenes-agents-<version>-<bucket>.parquet``.

    The prediction challenge split (``maps/prediction/prediction_scenes.json`` with the official
    scene lists, see :func:`read_prediction_split`) is written to ``<lake>/splits/`` with each
    instance's split (``train``, ``train_val``, ``val``: the split of its scene) and role for the
    experiment (train, validation, test).
    """
    from ._stream import Query, StreamOptions, write_splits, write_tracks

    if lake is None:
        raise ImporterError("import_nuscenes_agents needs lake=<folder>")
    root = Path(dataroot).expanduser().resolve()
    paths = _agent_paths(root, version)
    cat_recs = _load_json_list(paths["category"], "nuScenes table category.json")
    _require(cat_recs, ("token", "name"), paths["category"])
    if categories is None:
        wanted = [str(r["token"]) for r in cat_recs]
    else:
        pats = [categories] if isinstance(categories, str) else list(categories)
        wanted = [str(r["token"]) for r in cat_recs if any(fnmatch.fnmatchcase(str(r["name"]), p) for p in pats)]
        if not wanted:
            raise ImporterError(f"no nuScenes category matches {pats} (categories: "
                                f"{sorted(str(r['name']) for r in cat_recs)})", path=paths["category"])
    ann = _json_src({"sample_token": "VARCHAR", "instance_token": "VARCHAR", "translation": "DOUBLE[]",
                     "rotation": "DOUBLE[]"})
    # rotation [w, x, y, z] → yaw, as yaw_from_quaternion; a rotation that is not 4 numbers → NULL
    yaw = ("CASE WHEN len(a.rotation) = 4 THEN atan2(2 * (a.rotation[1] * a.rotation[4] + a.rotation[2] * a.rotation[3]),"
           " a.rotation[1] ^ 2 + a.rotation[2] ^ 2 - a.rotation[3] ^ 2 - a.rotation[4] ^ 2) END")
    # sample_annotation is streamed as a plain scan, in file order (the first of a repeated (instance,
    # sample) is the one kept); the small lookup tables are joined to each batch in memory
    sql = ("SELECT a.instance_token AS log_id, a.sample_token AS _sample,"
           " CASE WHEN len(a.translation) >= 2 THEN a.translation[1] END AS x,"
           " CASE WHEN len(a.translation) >= 2 THEN a.translation[2] END AS y,"
           f" {yaw} AS yaw FROM {ann} a")
    query = Query(sql, [str(paths["sample_annotation"])], label=str(paths["sample_annotation"]),
                  size_bytes=paths["sample_annotation"].stat().st_size // 4)  # JSON: ≈ 4× the Parquet-like bytes
    resolve = _agent_lookups(paths, wanted)
    scene_of: dict[str, str] = {}

    def collect(t: pa.Table) -> pa.Table:
        t = resolve(t)
        g = pa.table({"l": t.column("log_id"), "s": t.column("scene")}).group_by(["l", "s"]).aggregate([])
        for lid, sc in zip(g.column("l").to_pylist(), g.column("s").to_pylist(), strict=True):
            if lid is not None and sc is not None:
                scene_of.setdefault(lid, sc)
        return t

    split: PredictionSplit | None = None
    notes: dict[str, Any] = {"version": version, "categories": list(categories) if categories else None,
                             "category_tokens": len(wanted)}
    split_file = root / "maps" / "prediction" / "prediction_scenes.json"
    if split_file.is_file():
        split = read_prediction_split(root, split_scenes)
    else:
        notes["prediction_split"] = f"not found: {split_file} (the experiment uses the log-hash split)"

    def after(store: Lake, summary: ImportSummary) -> None:
        if split is None:
            return
        if not split.scenes:
            summary.notes["prediction_split"] = ("prediction_scenes.json found, but no official scene lists "
                                                 "(install nuscenes-devkit or pass --splits)")
            return
        ids = sorted(scene_of)
        names = [split.split_of(scene_of[i]) for i in ids]
        challenge = {tok.split("_")[0] for toks in split.tokens.values() for tok in toks}
        path = write_splits(store, f"nuscenes-agents-{version}", ids, names, SPLIT_ROLES, "nuscenes")
        summary.notes["prediction_split"] = {
            "file": path, "split_source": split.split_source,
            "instances_by_split": {k: sum(1 for n in names if n == k) for k in sorted({n for n in names if n})},
            "instances_without_split": sum(1 for n in names if n is None),
            "challenge_instances_imported": sum(1 for i in ids if i in challenge),
        }

    return write_tracks(lake, [query], StreamOptions(name=version, prefix=AGENTS_PREFIX), source="nuscenes-agents",
                        params={"dataroot": str(root), "version": version, "categories": notes["categories"]},
                        notes=notes, batch_fn=collect, after_write=after, progress=progress,
                        record_extra={"prediction_split": split.to_dict() if split is not None else None})
