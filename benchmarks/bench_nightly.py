"""Benchmark: one night of the README's configuration on a ~1M-state simulated lake.

    python benchmarks/bench_nightly.py                        # ~7M raw rows -> ~1M states, then one night
    python benchmarks/bench_nightly.py --rows 1500000 --out /tmp/x.md

The lake is generated under ``.bench/`` (drive logs reused when present; tables rebuilt each time).
Reports the stage timings of the night (from the ``runs`` table), the peak RSS of the process and
the counts, with the command, machine and date. Runs with the allocator tunables the ``curation``
command runs with (``curation.runtime``, decision 0012) unless ``--default-allocator``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import resource
import shutil
import time
from pathlib import Path

from _machine import commit, emit, machine

from curation import runtime
from curation.lake import Lake
from curation.nightly import load_config, run_nightly
from curation.synth import SynthConfig, synthesize


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=7_100_000)
    ap.add_argument("--config", type=Path, default=Path("jobs/nightly.toml"))
    ap.add_argument("--dir", type=Path, default=Path(".bench"))
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--default-allocator", action="store_true",
                    help="keep glibc's malloc defaults (the curation command tunes them)")
    args = ap.parse_args()
    if not args.default_allocator:
        runtime.reexec_with_tuned_allocator()

    lake = args.dir / f"nightly-lake-{args.rows}"
    if not (lake / "drive_logs").is_dir():
        synthesize(lake, SynthConfig(vehicles=50, days=2, seed=21, rows_target=args.rows))
    for sub in ("tables", "manifests", "reports", "_curation.lock"):
        p = lake / sub
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    cfg = load_config(args.config)
    t0 = time.perf_counter()
    s = run_nightly(lake, config=cfg)
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    runs = {r["command"]: r for r in Lake(lake).read("runs").to_pylist() if r["run_id"] == s.run_id}
    rows = []
    for cmd in ("states", "cluster", "select"):
        if cmd in runs:
            tm = json.loads(runs[cmd]["timings"])
            rows.append(f"| {cmd} | {tm.get('total_s', float('nan')):.1f} | "
                        + ", ".join(f"{k} {v:.1f}" for k, v in tm.items() if k != "total_s") + " |")
    c = json.loads(runs["cluster"]["counts"]) if "cluster" in runs else {}
    st = json.loads(runs["states"]["counts"]) if "states" in runs else {}
    lines = [
        "# One night on a 1M-state lake",
        "",
        f"- command: `python benchmarks/bench_nightly.py --rows {args.rows} --config {args.config}"
        + (" --default-allocator`" if args.default_allocator else "`"),
        f"- date: {dt.date.today().isoformat()}, commit {commit()}; machine: {machine()}",
        "- allocator: " + (f"`GLIBC_TUNABLES={tun}`" if (tun := ":".join(
            f"{k}={v}" for k, v in runtime.allocator_tunables().items())) else "glibc defaults"),
        f"- lake: {st.get('rows_read', 0):,} raw rows, {st.get('states', 0):,} trajectory-states, "
        f"{st.get('logs', 0):,} logs, {st.get('dates', 0)} date partitions (cold start: nothing labeled yet)",
        f"- config: `{args.config}` (τ = {cfg.cluster.tau}, budget {cfg.select.budget}, α = {cfg.select.alpha}, "
        f"β = {cfg.select.beta})",
        "",
        "| stage | seconds | steps (s) |",
        "|---|---:|---|",
        *rows,
        f"| **night, wall** | **{wall:.1f}** | peak RSS {rss:.2f} GiB |",
        "",
        f"Clusters: {c.get('clusters', 0):,} ({c.get('singletons', 0):,} singletons, largest "
        f"{c.get('largest_cluster', 0):,}); states whose cluster is exact: {c.get('exact_states', 0):,}; "
        f"selected: {s.steps.get('select', {}).get('selected', 0):,}.",
    ]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
