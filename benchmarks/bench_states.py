"""Benchmark: raw drive-log rows per second for building trajectory-states, next to a plain DuckDB
scan of the same columns, measured in the same run.

    python benchmarks/bench_states.py                    # ≥ 5M-row simulated lake, 5 repeats
    python benchmarks/bench_states.py --rows 2000000 --repeats 3
    python benchmarks/bench_states.py --out docs/benchmarks/states.md

The lake is generated once under ``.bench/`` (reused when it exists). Timed, alternating, per repeat:

* ``scan (aggregate)``: ``SELECT count(*), sum(x), sum(y), sum(yaw), sum(timestamp_us), min(log_id)``
  over the same files: reads and decodes the five contract columns, produces nothing;
* ``scan (to Arrow)``: ``SELECT log_id, timestamp_us, x, y, yaw`` materialised as an Arrow table;
* ``build``: ``curation.states.build_states`` (all checks, interpolation, keyframes, Arrow output);
* ``run``: ``curation.states.run_states`` on a fresh copy of the table folder (build + Delta commits).

Medians are reported; the ratio build / scan is computed per repeat, then its median taken.
"""

from __future__ import annotations

import argparse
import datetime as dt
import shutil
import statistics
import sys
import time
from pathlib import Path

import duckdb

from _machine import commit, emit, machine

from curation.states import run_states
from curation.states.build import build_states
from curation.states.discover import discover, inspect_file
from curation.synth import SynthConfig, synthesize


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=5_200_000, help="approximate raw rows of the lake")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dir", type=Path, default=Path(".bench"))
    ap.add_argument("--out", type=Path, default=None, help="write the markdown result here")
    args = ap.parse_args()

    lake = args.dir / f"states-lake-{args.rows}"
    if not (lake / "drive_logs").is_dir():
        t0 = time.perf_counter()
        s = synthesize(lake, SynthConfig(vehicles=40, days=2, seed=11, rows_target=args.rows))
        print(f"generated {s.rows:,} rows in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    found = discover(lake)
    files = [inspect_file(f) for fs in found.files.values() for f in fs]
    paths = [f.path for f in files]
    con = duckdb.connect()
    con.execute("SET VARIABLE files = ?", [paths])
    scan_agg = ("SELECT count(*), sum(x), sum(y), sum(yaw), sum(timestamp_us), min(log_id) "
                "FROM read_parquet(getvariable('files'))")
    scan_arrow = "SELECT log_id, timestamp_us, x, y, yaw FROM read_parquet(getvariable('files'))"
    n_rows = con.sql("SELECT count(*) FROM read_parquet(getvariable('files'))").fetchall()[0][0]

    res: dict[str, list[float]] = {"scan_agg": [], "scan_arrow": [], "build": [], "run": []}
    ratio_agg, ratio_arrow = [], []
    steps: dict[str, list[float]] = {}
    n_states = 0
    build_states(files)  # warm the OS page cache and DuckDB
    for i in range(args.repeats):
        t = time.perf_counter(); con.sql(scan_agg).fetchall(); a = time.perf_counter() - t
        t = time.perf_counter(); con.sql(scan_arrow).to_arrow_table(); b = time.perf_counter() - t
        t = time.perf_counter(); r = build_states(files); c = time.perf_counter() - t
        n_states = r.states.num_rows
        shutil.rmtree(lake / "tables", ignore_errors=True)
        t = time.perf_counter(); run_states(lake); d = time.perf_counter() - t
        for k, v in zip(res, (a, b, c, d), strict=True):
            res[k].append(v)
        ratio_agg.append(c / a)
        ratio_arrow.append(c / b)
        for k, v in r.timings.items():
            steps.setdefault(k, []).append(v)
        print(f"repeat {i + 1}: scan {a:.3f} s, scan→arrow {b:.3f} s, build {c:.3f} s, run {d:.3f} s",
              file=sys.stderr)

    med = {k: statistics.median(v) for k, v in res.items()}
    lines = [
        "# Trajectory-state building: throughput",
        "",
        f"- command: `python benchmarks/bench_states.py --rows {args.rows} --repeats {args.repeats}`",
        f"- date: {dt.date.today().isoformat()}, commit {commit()}",
        f"- machine: {machine()}; DuckDB {duckdb.__version__}",
        f"- lake: {n_rows:,} raw rows in {len(files)} files (simulated fleet, `curation.synth`), "
        f"{n_states:,} trajectory-states",
        "",
        "| step | median s | raw rows/s |",
        "|---|---:|---:|",
        f"| plain scan, aggregate (5 columns decoded) | {med['scan_agg']:.3f} | {n_rows / med['scan_agg'] / 1e6:.1f} M |",
        f"| plain scan, to Arrow (5 columns) | {med['scan_arrow']:.3f} | {n_rows / med['scan_arrow'] / 1e6:.1f} M |",
        f"| **build states** (`build_states`) | {med['build']:.3f} | **{n_rows / med['build'] / 1e6:.1f} M** |",
        f"| states run incl. Delta commits (`run_states`) | {med['run']:.3f} | {n_rows / med['run'] / 1e6:.1f} M |",
        "",
        f"Build / plain scan (median of per-repeat ratios): **{statistics.median(ratio_agg):.1f}×** the aggregate "
        f"scan, **{statistics.median(ratio_arrow):.1f}×** the scan to Arrow.",
        "",
        "Build steps (median s): " + ", ".join(f"{k} {statistics.median(v):.3f}" for k, v in steps.items()),
        "",
        f"All repeats (s): scan {', '.join(f'{x:.3f}' for x in res['scan_agg'])}; "
        f"build {', '.join(f'{x:.3f}' for x in res['build'])}.",
    ]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
