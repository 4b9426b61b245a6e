"""Benchmark: the report of a ~1M-state lake after two nights with labels (target: ≤ 30 s, ≤ 10 MB).

    python benchmarks/bench_report.py                         # ~7.1M raw rows -> ~1M states
    python benchmarks/bench_report.py --rows 100000 --out /tmp/x.md

The lake is built once under ``.bench/report-lake-<rows>/`` and reused: night 1 (drive logs of the
first date, the nightly job, the whole selection labeled), night 2 (the second date, the nightly
job with the new labels, the selection labeled again). Then the report of the newest run is built
``--repeat`` times; the time of each, the page's size and what it sampled are printed with the
command, machine, date and load. Tags reach the report through ``tagged_states`` only.
"""

from __future__ import annotations

import argparse
import datetime as dt
import html
import os
import re
import resource
import time
from pathlib import Path

from _machine import commit, emit, machine

from curation import runtime
from curation.lake import Lake
from curation.nightly import load_config
from curation.report import ReportConfig, build_report
from curation.report.demo import two_nights


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=7_100_000, help="raw drive-log rows over both nights")
    ap.add_argument("--vehicles", type=int, default=50)
    ap.add_argument("--config", type=Path, default=Path("jobs/nightly.toml"))
    ap.add_argument("--dir", type=Path, default=Path(".bench"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    runtime.reexec_with_tuned_allocator()

    lake = args.dir / f"report-lake-{args.rows}"
    t0 = time.perf_counter()
    two_nights(lake, args.rows, args.vehicles, load_config(args.config))
    built = time.perf_counter() - t0
    load_before = os.getloadavg()
    secs = []
    page = lake / "reports" / "bench" / "report.html"
    for i in range(args.repeat):
        t0 = time.perf_counter()
        build_report(lake, out=page, config=ReportConfig(seed=i))
        secs.append(time.perf_counter() - t0)
    load_after = os.getloadavg()
    size_mb = page.stat().st_size / 1e6
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    lk = Lake(lake)
    n_states = lk.read("trajectory_states", columns=["state_id"]).num_rows
    n_labels = lk.read("labels", columns=["state_id"]).num_rows
    text = page.read_text()
    sampled = [html.unescape(li) for li in re.findall(r"<li>(.*?)</li>", text[text.index('<section id="sampling"'):])]
    lines = [
        "# The report of a 1M-state lake",
        "",
        (f"- command: `python benchmarks/bench_report.py --rows {args.rows} --vehicles {args.vehicles} "
         f"--repeat {args.repeat}`"),
        f"- date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC, commit {commit()}; machine: {machine()}",
        (f"- load average (1/5/15 min) before: {load_before[0]:.2f} / {load_before[1]:.2f} / {load_before[2]:.2f}, "
         f"after: {load_after[0]:.2f} / {load_after[1]:.2f} / {load_after[2]:.2f}"),
        f"- lake: {n_states:,} trajectory-states over two nights, {n_labels:,} labels (both selections labeled)"
        + (f"; built in {built:.0f} s" if built > 1 else "; reused"),
        "",
        "| | value | target |",
        "|---|---:|---:|",
        f"| report, seconds (each of {args.repeat} runs) | {' / '.join(f'{s:.1f}' for s in secs)} | ≤ 30 |",
        f"| page size | {size_mb:.2f} MB | ≤ 10 MB |",
        f"| peak RSS of the process | {rss:.2f} GiB | |",
        "",
        "What the page sampled (as it says itself):",
        "",
        *[f"- {s}" for s in sampled],
    ]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
