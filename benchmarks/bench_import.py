"""Benchmark: import throughput (input rows per second) and peak memory of every streaming importer
on a generated input of ≥ 5M rows.

    python benchmarks/bench_import.py                          # 5M rows per importer
    python benchmarks/bench_import.py --rows 500000 --only tracks-csv av2
    python benchmarks/bench_import.py --out docs/benchmarks/import.md

Inputs are generated once under ``.bench/import/`` (reused when they exist), laid out as each
dataset publishes them:

* ``tracks-csv`` / ``tracks-parquet``: one tracks file (``id, t, x, y, speed``; 10 Hz, epoch
  seconds, no heading: derived from the motion), ``curation import tracks --map …``;
* ``av2``: Argoverse 2 scenario Parquet files (``<split>/<id>/scenario_<id>.parquet``, 110 steps,
  50 tracks each);
* ``nuscenes-agents``: a devkit dataroot whose ``sample_annotation.json`` holds the rows (scenes
  of 40 keyframes, 50 vehicles each);
* ``sumo``: an FCD CSV as ``xml2csv.py`` writes it.

Each import runs in a fresh child process into an empty lake; its wall time and its peak resident
memory (the child's own ``VmHWM``, read at its end) are reported. The machine may be shared: the
load average (``uptime``) is recorded before every import.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from _machine import commit, emit, machine

KINDS = ("tracks-csv", "tracks-parquet", "av2", "nuscenes-agents", "sumo")
T0_S = 1_700_000_000.0
LIMIT_MIB = 1024


# ---- inputs --------------------------------------------------------------------------------------
def _tracks_table(rows: int, per_track: int = 1000) -> pa.Table:
    """(id, t, x, y, speed): tracks of ``per_track`` rows at 10 Hz, arcs at 5–25 m/s."""
    n_tracks = math.ceil(rows / per_track)
    rng = np.random.default_rng(0)
    k = np.tile(np.arange(per_track), n_tracks)[:rows]
    tid = np.repeat(np.arange(n_tracks), per_track)[:rows]
    v = rng.uniform(5, 25, n_tracks)[tid]
    w = rng.uniform(-0.1, 0.1, n_tracks)[tid]
    yaw0 = rng.uniform(-np.pi, np.pi, n_tracks)[tid]
    t = 0.1 * k
    yaw = yaw0 + w * t
    x = rng.uniform(-1e4, 1e4, n_tracks)[tid] + v * t * np.cos(yaw)
    y = rng.uniform(-1e4, 1e4, n_tracks)[tid] + v * t * np.sin(yaw)
    return pa.table({"id": pa.array([f"veh{i}" for i in tid]), "t": T0_S + t, "x": x, "y": y, "speed": v,
                     "yaw": yaw})


def make_tracks(root: Path, rows: int, fmt: str) -> Path:
    path = root / f"tracks.{fmt}"
    if not path.exists():
        t = _tracks_table(rows).drop_columns(["yaw"])
        tmp = path.with_suffix(".tmp")
        if fmt == "csv":
            pacsv.write_csv(t, tmp)
        else:
            pq.write_table(t, tmp, row_group_size=1 << 17)
        tmp.rename(path)
    return path


def make_av2(root: Path, rows: int, tracks: int = 50, steps: int = 110) -> Path:
    folder = root / "av2"
    if (folder / ".done").exists():
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    n_files = math.ceil(rows / (tracks * steps))
    rng = np.random.default_rng(1)
    k = np.tile(np.arange(steps), tracks)
    tid = np.repeat(np.arange(tracks), steps)
    for f in range(n_files):
        sid = f"00000000-0000-4000-8000-{f:012d}"
        v, hd = rng.uniform(0, 20, tracks)[tid], rng.uniform(-np.pi, np.pi, tracks)[tid]
        start = 1_650_000_000_000_000_000 + f * 11_000_000_000
        n = tid.size
        t = pa.table({
            "observed": k < 50, "track_id": pa.array([str(i) for i in tid]),
            "object_type": pa.array(["vehicle"] * n), "object_category": pa.array(np.where(tid == 0, 3, 1)),
            "timestep": k, "position_x": rng.uniform(-500, 500, tracks)[tid] + v * 0.1 * k * np.cos(hd),
            "position_y": rng.uniform(-500, 500, tracks)[tid] + v * 0.1 * k * np.sin(hd), "heading": hd,
            "velocity_x": v * np.cos(hd), "velocity_y": v * np.sin(hd), "scenario_id": pa.array([sid] * n),
            "start_timestamp": pa.array([start] * n, pa.int64()),
            "end_timestamp": pa.array([start + (steps - 1) * 100_000_000] * n, pa.int64()),
            "num_timestamps": pa.array([steps] * n, pa.int64()), "focal_track_id": pa.array(["0"] * n),
            "city": pa.array(["miami"] * n)})
        p = folder / "train" / sid / f"scenario_{sid}.parquet"
        p.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(t, p)
    (folder / ".done").write_text("")
    return folder


def make_nuscenes_agents(root: Path, rows: int, per_scene: int = 50, samples: int = 40) -> Path:
    folder = root / "nuscenes"
    tdir = folder / "v1.0-trainval"
    if (folder / ".done").exists():
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    tdir.mkdir(parents=True)
    n_scenes = math.ceil(rows / (per_scene * samples))
    rng = np.random.default_rng(2)
    with (tdir / "log.json").open("w") as f:
        json.dump([{"token": "log-0", "logfile": "n015-2018-08-01", "vehicle": "n015", "date_captured": "2018-08-01",
                    "location": "singapore-onenorth"}], f)
    with (tdir / "category.json").open("w") as f:
        json.dump([{"token": "cat-car", "name": "vehicle.car", "description": ""}], f)
    with (tdir / "scene.json").open("w") as f:
        json.dump([{"token": f"sc{s}", "name": f"scene-{s:05d}", "description": "", "log_token": "log-0",
                    "nbr_samples": samples, "first_sample_token": f"sc{s}-s0",
                    "last_sample_token": f"sc{s}-s{samples - 1}"} for s in range(n_scenes)], f)
    t0 = 1_533_151_603_500_000
    with (tdir / "sample.json").open("w") as f:
        f.write("[")
        for s in range(n_scenes):
            f.write(",".join(json.dumps({"token": f"sc{s}-s{k}", "timestamp": t0 + s * 30_000_000 + 500_000 * k,
                                         "scene_token": f"sc{s}", "prev": "", "next": ""}) for k in range(samples)))
            f.write("," if s < n_scenes - 1 else "")
        f.write("]")
    with (tdir / "instance.json").open("w") as f:
        json.dump([{"token": f"i{s}-{j}", "category_token": "cat-car", "nbr_annotations": samples,
                    "first_annotation_token": "", "last_annotation_token": ""}
                   for s in range(n_scenes) for j in range(per_scene)], f)
    with (tdir / "sample_annotation.json").open("w") as f:
        f.write("[")
        first = True
        for s in range(n_scenes):
            v, yaw = rng.uniform(0, 15, per_scene), rng.uniform(-np.pi, np.pi, per_scene)
            x0, y0 = rng.uniform(0, 2000, per_scene), rng.uniform(0, 2000, per_scene)
            parts = []
            for j in range(per_scene):
                q = f"[{math.cos(yaw[j] / 2):.9f}, 0.0, 0.0, {math.sin(yaw[j] / 2):.9f}]"
                for k in range(samples):
                    d = v[j] * 0.5 * k
                    parts.append(f'{{"token": "a{s}-{j}-{k}", "sample_token": "sc{s}-s{k}", "instance_token": '
                                 f'"i{s}-{j}", "visibility_token": "4", "attribute_tokens": [], "translation": '
                                 f'[{x0[j] + d * math.cos(yaw[j]):.4f}, {y0[j] + d * math.sin(yaw[j]):.4f}, 1.0], '
                                 f'"size": [1.9, 4.5, 1.6], "rotation": {q}, "prev": "", "next": "", '
                                 f'"num_lidar_pts": 10, "num_radar_pts": 1}}')
            f.write(("" if first else ",") + ",".join(parts))
            first = False
        f.write("]")
    (folder / ".done").write_text("")
    return folder


def make_sumo(root: Path, rows: int) -> Path:
    path = root / "fcd.csv"
    if not path.exists():
        t = _tracks_table(rows)
        yaw = np.asarray(t.column("yaw"))
        out = pa.table({"timestep_time": pc.subtract(t.column("t"), T0_S), "vehicle_id": t.column("id"),
                        "vehicle_x": t.column("x"), "vehicle_y": t.column("y"),
                        "vehicle_angle": np.degrees(np.pi / 2 - yaw) % 360, "vehicle_speed": t.column("speed")})
        tmp = path.with_suffix(".tmp")
        pacsv.write_csv(out, tmp, pacsv.WriteOptions(delimiter=";"))
        tmp.rename(path)
    return path


# ---- one import in a child process ---------------------------------------------------------------
def child(kind: str, src: str, lake: str) -> None:
    from curation import importers as im

    t = time.perf_counter()
    if kind.startswith("tracks"):
        s = im.import_tracks([src], lake, im.TrackMapping(columns=im.parse_map("log_id=id,time=t,x=x,y=y,speed=speed")))
    elif kind == "av2":
        s = im.import_argoverse2([src], lake)
    elif kind == "nuscenes-agents":
        s = im.import_nuscenes_agents(src, "v1.0-trainval", lake=lake)
    elif kind == "sumo":
        s = im.import_sumo(src, lake, start="2024-05-01T00:00:00Z")
    else:
        raise SystemExit(f"unknown kind {kind}")
    print(json.dumps({"rows": s.rows, "logs": s.logs, "files": len(s.files), "seconds": time.perf_counter() - t,
                      "skipped": s.skipped, "peak_rss_mib": _vm_hwm_mib()}))


def _vm_hwm_mib() -> float:
    """Peak resident memory of this process since its exec (``VmHWM``), MiB. Not ``ru_maxrss``:
    Linux carries the parent's peak over a (v)fork + exec into the child's ``ru_maxrss``."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM in /proc/self/status")


def run_child(kind: str, src: Path, lake: Path) -> dict[str, float]:
    shutil.rmtree(lake, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                        os.environ.get("PYTHONPATH", "")]))
    w = time.perf_counter()
    proc = subprocess.Popen([sys.executable, __file__, "--child", kind, str(src), str(lake)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, text=True)
    out, err = proc.communicate()
    wall = time.perf_counter() - w
    if proc.returncode != 0:
        return {"error": (err.strip().splitlines() or ["?"])[-1][:300], "wall_s": wall}
    res = json.loads(out.strip().splitlines()[-1])
    res["wall_s"] = wall
    return res


def input_rows(kind: str, src: Path) -> int:
    """The rows of the generated input (annotations, scenario rows, CSV / Parquet rows)."""
    import duckdb

    if kind == "nuscenes-agents":
        q, arg = "SELECT count(*) FROM read_json(?, format = 'array', columns = {token: 'VARCHAR'})", \
            str(src / "v1.0-trainval" / "sample_annotation.json")
    elif kind == "av2":
        q, arg = "SELECT count(*) FROM read_parquet(?)", str(src / "*" / "*" / "*.parquet")
    elif src.suffix == ".parquet":
        q, arg = "SELECT count(*) FROM read_parquet(?)", str(src)
    else:
        q, arg = "SELECT count(*) FROM read_csv(?, header = true)", str(src)
    con = duckdb.connect(":memory:")
    try:
        return int(con.execute(q, [arg]).fetchall()[0][0])
    finally:
        con.close()


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=5_000_000)
    ap.add_argument("--only", nargs="+", choices=KINDS, default=list(KINDS))
    ap.add_argument("--work", type=Path, default=Path(".bench/import"))
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--child", nargs=3, metavar=("KIND", "SRC", "LAKE"), default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child)
        return
    work = args.work / f"{args.rows}"
    work.mkdir(parents=True, exist_ok=True)
    makers = {"tracks-csv": lambda: make_tracks(work, args.rows, "csv"),
              "tracks-parquet": lambda: make_tracks(work, args.rows, "parquet"),
              "av2": lambda: make_av2(work, args.rows), "nuscenes-agents": lambda: make_nuscenes_agents(work, args.rows),
              "sumo": lambda: make_sumo(work, args.rows)}
    started = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"Command: `python benchmarks/bench_import.py --rows {args.rows}"
             + (f" --only {' '.join(args.only)}" if args.only != list(KINDS) else "") + "`",
             f"Machine: {machine()}", f"Commit: {commit()}, started {started}", "",
             "rows/s = input rows / wall time of the import's process (start-up and imports included).", "",
             "| importer | input | input size | input rows | rows written | logs | wall s | rows/s | peak RSS MiB | "
             "≤ 1 GiB | load before (uptime) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind in args.only:
        t = time.perf_counter()
        src = makers[kind]()
        gen = time.perf_counter() - t
        size = sum(p.stat().st_size for p in ([src] if src.is_file() else src.rglob("*") if src.is_dir() else [])
                   if p.is_file())
        load = uptime().split("load average:")[-1].strip()
        r = run_child(kind, src, work / f"lake-{kind}")
        r["input_rows"] = input_rows(kind, src)
        print(f"{kind}: generated in {gen:.0f} s; {r}", file=sys.stderr, flush=True)
        if "error" in r:
            lines.append(f"| {kind} | {src.name} | {size / 2**20:,.0f} MiB | {r['input_rows']:,} | failed after "
                         f"{r['wall_s']:.0f} s: {r['error']} | | | | | | {load} |")
            emit(lines, args.out)
            continue
        lines.append(f"| {kind} | {src.name} | {size / 2**20:,.0f} MiB | {r['input_rows']:,} | {r['rows']:,} | "
                     f"{r['logs']:,} | {r['wall_s']:.1f} | {r['input_rows'] / r['wall_s']:,.0f} | {r['peak_rss_mib']:,.0f} | "
                     f"{'yes' if r['peak_rss_mib'] <= LIMIT_MIB else '**no**'} | {load} |")
        shutil.rmtree(work / f"lake-{kind}", ignore_errors=True)
        emit(lines, args.out)  # after every importer, so that a cut-off run keeps what it measured


if __name__ == "__main__":
    main()
