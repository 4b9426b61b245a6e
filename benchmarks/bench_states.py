"""Benchmark: raw drive-log rows per second for building trajectory-states, next to a plain DuckDB
scan of the same columns, measured in the same run.

    python benchmarks/bench_states.py                    # ≥ 5M-row simulated lake, 5 repeats
    python benchmarks/bench_states.py --rows 2000000 --repeats 3
    python benchmarks/bench_states.py --out docs/benchmarks/states.md

The lake is generated once under ``.bench/`` (reused when it exists). Timed, one after the other, per
repeat:

* ``scan (aggregate)``: ``SELECT count(*), sum(x), sum(y), sum(yaw), sum(timestamp_us), min(log_id)``
  over the same files: reads and decodes the five contract columns, produces nothing;
* ``scan (to Arrow)``: ``SELECT log_id, timestamp_us, x, y, yaw`` materialised as an Arrow table;
* ``scan (all columns, to Arrow)``: every column of the files (what the build reads), as Arrow;
* ``build``: ``curation.states.build_states`` (all checks, interpolation, keyframes, Arrow output),
  default engine (DuckDB scan + numba passes);
* ``build, SQL engine``: the same with ``engine='sql'`` (every step in DuckDB, the previous default);
* ``run``: ``curation.states.run_states`` on a fresh copy of the table folder (build + Delta commits).

The script runs with the allocator tunables the ``curation`` command runs with (``curation.runtime``,
decision 0012) unless ``--default-allocator``. ``--ab N`` then adds N interleaved pairs of
``build_states`` in two worker processes that differ only in those tunables (tuned, defaults),
with the median of the per-pair time ratios.

Medians are reported, with the CPU seconds of this process (all threads) next to the wall time; the
ratios are computed per repeat, then their median taken. The machine may be shared: the 1-minute
load average is recorded before every repeat.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import duckdb

from _machine import commit, emit, machine

from curation import runtime
from curation.states import run_states
from curation.states.build import build_states
from curation.states.discover import discover, inspect_file
from curation.synth import SynthConfig, synthesize


def timed(fn: Callable[[], Any]) -> tuple[float, float, Any]:
    """(wall s, CPU s of this process, result) of one call."""
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w, time.process_time() - c, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=5_200_000, help="approximate raw rows of the lake")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dir", type=Path, default=Path(".bench"))
    ap.add_argument("--no-sql", action="store_true", help="skip the SQL engine (the slow reference)")
    ap.add_argument("--out", type=Path, default=None, help="write the markdown result here")
    ap.add_argument("--default-allocator", action="store_true",
                    help="keep glibc's malloc defaults (the curation command tunes them)")
    ap.add_argument("--ab", type=int, default=0, metavar="N",
                    help="add N interleaved build pairs: tuned allocator vs defaults, in two processes")
    ap.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        return _worker(args.worker)
    if not args.default_allocator:
        runtime.reexec_with_tuned_allocator()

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
    scan_all = "SELECT * FROM read_parquet(getvariable('files'), union_by_name = true)"
    n_rows = con.sql("SELECT count(*) FROM read_parquet(getvariable('files'))").fetchall()[0][0]
    n_cols = len(con.sql(scan_all + " LIMIT 0").columns)

    steps: dict[str, Callable[[], Any]] = {
        "scan_agg": lambda: con.sql(scan_agg).fetchall(),
        "scan_arrow": lambda: con.sql(scan_arrow).to_arrow_table(),
        "scan_all": lambda: con.sql(scan_all).to_arrow_table(),
        "build": lambda: build_states(files),
    }
    if not args.no_sql:
        steps["build_sql"] = lambda: build_states(files, engine="sql")

    steps["run"] = lambda: run_states(lake)  # on an empty table folder (removed before, untimed)
    wall: dict[str, list[float]] = {k: [] for k in steps}
    cpu: dict[str, list[float]] = {k: [] for k in steps}
    ratios: dict[str, list[float]] = {}
    build_steps: dict[str, list[float]] = {}
    loads: list[float] = []
    n_states = 0
    build_states(files)  # warm the OS page cache, DuckDB and the compiled kernels
    for i in range(args.repeats):
        loads.append(os.getloadavg()[0])
        for k, fn in steps.items():
            if k == "run":
                shutil.rmtree(lake / "tables", ignore_errors=True)
            w, c, out = timed(fn)
            wall[k].append(w)
            cpu[k].append(c)
            if k == "build":
                n_states = out.states.num_rows
                for s, v in out.timings.items():
                    build_steps.setdefault(s, []).append(v)
        for base in ("scan_agg", "scan_arrow", "scan_all"):
            ratios.setdefault(base, []).append(wall["build"][-1] / wall[base][-1])
        if "build_sql" in wall:
            ratios.setdefault("sql_over_build", []).append(wall["build_sql"][-1] / wall["build"][-1])
        print(f"repeat {i + 1} (load {loads[-1]:.2f}): "
              + ", ".join(f"{k} {wall[k][-1]:.3f} s" for k in steps), file=sys.stderr)

    med = {k: statistics.median(v) for k, v in wall.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpu.items()}
    rm = {k: statistics.median(v) for k, v in ratios.items()}
    labels = {
        "scan_agg": "plain scan, aggregate (5 columns decoded)",
        "scan_arrow": "plain scan, to Arrow (5 columns)",
        "scan_all": f"plain scan, to Arrow (all {n_cols} columns the build reads)",
        "build": "**build states** (`build_states`, DuckDB scan + numba passes)",
        "build_sql": "build states, SQL engine (`engine='sql'`, the previous default)",
        "run": "states run incl. Delta commits (`run_states`)",
    }
    ab = _allocator_ab(lake, args.ab) if args.ab else None
    tunables = runtime.allocator_tunables()
    cmd = f"python benchmarks/bench_states.py --rows {args.rows} --repeats {args.repeats}"
    cmd += " --default-allocator" if args.default_allocator else ""
    cmd += f" --ab {args.ab}" if args.ab else ""
    lines = [
        "# Trajectory-state building: throughput",
        "",
        f"- command: `{cmd}{' --no-sql' if args.no_sql else ''}`",
        f"- date: {dt.date.today().isoformat()}, commit {commit()}",
        f"- machine: {machine()}; DuckDB {duckdb.__version__}",
        "- allocator: " + ("`GLIBC_TUNABLES=" + ":".join(f"{k}={v}" for k, v in tunables.items()) + "`"
                           if tunables else "glibc defaults"),
        f"- 1-minute load average before each repeat: {', '.join(f'{x:.2f}' for x in loads)}",
        f"- lake: {n_rows:,} raw rows in {len(files)} files (simulated fleet, `curation.synth`), "
        f"{n_states:,} trajectory-states",
        "",
        "| step | median wall s | median CPU s | raw rows/s (wall) |",
        "|---|---:|---:|---:|",
    ]
    for k in steps:
        rate = f"{n_rows / med[k] / 1e6:.1f} M"
        lines.append(f"| {labels[k]} | {med[k]:.3f} | {med_cpu[k]:.3f} | "
                     + (f"**{rate}**" if k == "build" else rate) + " |")
    lines += [
        "",
        "Build / plain scan (median of per-repeat wall-time ratios): "
        f"**{rm['scan_agg']:.1f}×** the aggregate scan, **{rm['scan_arrow']:.1f}×** the scan to Arrow, "
        f"**{rm['scan_all']:.1f}×** the scan of all columns to Arrow."
        + (f" SQL engine / default engine: **{rm['sql_over_build']:.1f}×**." if "sql_over_build" in rm else ""),
        "",
        "Build steps (median s, per file group; the groups run in parallel): "
        + ", ".join(f"{k} {statistics.median(v):.3f}" for k, v in build_steps.items()),
        "",
        "All repeats (wall s): " + "; ".join(f"{k} {', '.join(f'{x:.3f}' for x in wall[k])}" for k in steps) + ".",
    ]
    if ab:
        lines += ["", f"Allocator A/B ({args.ab} interleaved pairs of `build_states`, one worker process each):", "",
                  "| allocator | median wall s | median user s | median system s | median minor faults |",
                  "|---|---:|---:|---:|---:|"]
        for name, rows in ab.items():
            lines.append(f"| {name} | {statistics.median(r[0] for r in rows):.3f} | "
                         f"{statistics.median(r[1] for r in rows):.3f} | {statistics.median(r[2] for r in rows):.3f} | "
                         f"{int(statistics.median(r[3] for r in rows)):,} |")
        ratio = statistics.median(t[0] / d[0] for t, d in zip(ab["tuned"], ab["defaults"], strict=True))
        lines += ["", f"Tuned / defaults, median of per-pair wall-time ratios: **{ratio:.3f}**; "
                  f"raw rows/s of the tuned worker's median: {n_rows / statistics.median(r[0] for r in ab['tuned']) / 1e6:.1f} M."]
    emit(lines, args.out)


def _worker(lake: Path) -> None:
    """One side of the allocator A/B: a build per line read, its (wall, user, system s, faults)."""
    import resource

    files = [inspect_file(f) for fs in discover(lake).files.values() for f in fs]
    build_states(files)
    print("ready", flush=True)
    for _ in sys.stdin:
        r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        build_states(files)
        w, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF)
        print(f"{w} {r1.ru_utime - r0.ru_utime} {r1.ru_stime - r0.ru_stime} {r1.ru_minflt - r0.ru_minflt}", flush=True)


def _allocator_ab(lake: Path, pairs: int) -> dict[str, list[list[float]]]:
    base = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", runtime.OPT_OUT)}
    tuned = runtime.tuned_environ(base) or base
    envs = {"tuned": tuned, "defaults": base | {runtime.OPT_OUT: "0"}}
    procs = {k: subprocess.Popen([sys.executable, __file__, "--worker", str(lake)], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True, env=env) for k, env in envs.items()}
    for p in procs.values():
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    out: dict[str, list[list[float]]] = {k: [] for k in procs}
    for i in range(pairs):
        for k in (list(procs) if i % 2 == 0 else list(procs)[::-1]):
            p = procs[k]
            assert p.stdin is not None and p.stdout is not None
            p.stdin.write("go\n")
            p.stdin.flush()
            out[k].append([float(x) for x in p.stdout.readline().split()])
        print(f"A/B pair {i + 1}: " + ", ".join(f"{k} {v[-1][0]:.3f} s" for k, v in out.items()), file=sys.stderr)
    for p in procs.values():
        assert p.stdin is not None
        p.stdin.close()
        p.wait()
    return out


if __name__ == "__main__":
    main()
