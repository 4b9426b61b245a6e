"""Benchmark and documentation helper for the fleet simulator.

    python benchmarks/bench_synth.py                      # rows/s at 1M and 5M rows
    python benchmarks/bench_synth.py --rows 1000000       # one size
    python benchmarks/bench_synth.py --shares             # manoeuvre-share table, 20 vehicles x 2 days
    python benchmarks/bench_synth.py --shares --figure docs/img/synth_paths.png

Run from the repository root (``PYTHONPATH=.`` if the package is not installed).
Lakes are written under a temporary folder (or ``--dir``) and deleted afterwards.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import shutil
import sys
import tempfile
import time

from curation.synth import MANEUVERS, SynthConfig, synthesize


def machine() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "?")
    except OSError:
        model = platform.processor() or "?"
    return f"{platform.node()} | {model} | {os.cpu_count()} logical CPUs | Python {platform.python_version()}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, nargs="*", default=None, help="lake sizes (rows) to time")
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--shares", action="store_true", help="print the manoeuvre-share table")
    ap.add_argument("--figure", default=None, help="with --shares: write the path figure here")
    ap.add_argument("--dir", default=None, help="where to write the lakes (default: a temp dir)")
    a = ap.parse_args()
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {machine()}")
    print(f"date:    {datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')}")
    root = a.dir or tempfile.mkdtemp(prefix="bench_synth_")
    try:
        if a.shares:
            cfg = SynthConfig(vehicles=20, days=2)
            lake = os.path.join(root, "shares")
            s = synthesize(lake, cfg)
            print(f"\nlake: SynthConfig(vehicles=20, days=2) defaults -> {s.rows:,} rows, {s.logs} logs, "
                  f"{sum(s.maneuver_seconds.values()) / 3600:.1f} h logged, {s.seconds:.1f} s\n")
            share = s.maneuver_share()
            print("| manoeuvre | share of time | hours |")
            print("|---|---:|---:|")
            for m in sorted(MANEUVERS, key=lambda m: -share[m]):
                print(f"| `{m}` | {100 * share[m]:.2f} % | {s.maneuver_seconds[m] / 3600:.2f} |")
            if a.figure:
                from curation.synth.plot import plot_lake
                plot_lake(lake, cfg, a.figure)
                print(f"\nfigure: {a.figure}")
        sizes = a.rows if a.rows is not None else ([] if a.shares else [1_000_000, 5_000_000])
        if sizes:
            print("\n| rows target | rows written | files | seconds | rows/s |")
            print("|---:|---:|---:|---:|---:|")
        for n in sizes:
            lake = os.path.join(root, f"rows{n}")
            cfg = SynthConfig(vehicles=a.vehicles, days=max(1, round(n / (a.vehicles * 150_000))),
                              rows_target=n)
            t = time.perf_counter()
            s = synthesize(lake, cfg)
            dt = time.perf_counter() - t
            print(f"| {n:,} | {s.rows:,} | {s.files} | {dt:.2f} | {s.rows / dt:,.0f} |", flush=True)
            shutil.rmtree(lake, ignore_errors=True)
    finally:
        if a.dir is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
