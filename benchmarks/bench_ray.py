"""Benchmark: state building as Ray tasks with 1 and 2 workers on the same lake, in one run.

    python benchmarks/bench_ray.py                      # the 5.2M-row lake of bench_states.py
    python benchmarks/bench_ray.py --rows 2000000 --repeats 3

A local Ray runtime is started once per worker count (``ray.init(num_cpus=W)``); the lake's files
are split into ``2 × W`` log-disjoint groups (``--groups``), one Ray task each. Reported: the median
wall time of ``build_states(..., backend='ray')`` per worker count, the speed-up, and the mean
per-task cost (the input to sizing a cluster).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics
import time
from pathlib import Path

from curation.states.build import build_states
from curation.states.discover import discover, inspect_file
from curation.synth import SynthConfig, synthesize


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=5_200_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dir", type=Path, default=Path(".bench"))
    args = ap.parse_args()
    import ray

    lake = args.dir / f"states-lake-{args.rows}"
    if not (lake / "drive_logs").is_dir():
        synthesize(lake, SynthConfig(vehicles=40, days=2, seed=11, rows_target=args.rows))
    found = discover(lake)
    files = [inspect_file(f) for fs in found.files.values() for f in fs]
    rows = sum(f.num_rows for f in files)
    res: dict[int, list[float]] = {}
    for workers in (1, 2):
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        build_states(files, backend="ray", threads=2 * workers)  # warm the workers
        res[workers] = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            r = build_states(files, backend="ray", threads=2 * workers)
            res[workers].append(time.perf_counter() - t0)
        ray.shutdown()
    m1, m2 = statistics.median(res[1]), statistics.median(res[2])
    print(f"# State building on Ray: 1 vs 2 workers\n\n"
          f"- command: `python benchmarks/bench_ray.py --rows {args.rows} --repeats {args.repeats}`\n"
          f"- date: {dt.date.today().isoformat()}; {os.cpu_count()} logical CPUs; lake {rows:,} raw rows, "
          f"{len(files)} files, {r.states.num_rows:,} states\n\n"
          f"| workers | tasks | median s | raw rows/s |\n|---:|---:|---:|---:|\n"
          f"| 1 | 2 | {m1:.2f} | {rows / m1 / 1e6:.2f} M |\n| 2 | 4 | {m2:.2f} | {rows / m2 / 1e6:.2f} M |\n\n"
          f"Speed-up with 2 workers: **{m1 / m2:.2f}×**. One worker-second builds {rows / m1 / 1e6:.2f} M raw rows "
          f"(all repeats: 1 worker {res[1]}, 2 workers {res[2]}).")


if __name__ == "__main__":
    main()
