"""Benchmark: budgeted selection of B = 10,000 from 1M tagged states (SPEC §6), pure and end to end.

Cluster sizes: 30 % of the states are singletons, the rest a Pareto heavy tail of clusters plus one
giant cluster of 100k states; 10 % of the states are labeled. ``run_select`` runs on a generated
Delta ``trajectory_states`` table (only the columns selection reads are filled in).

    python benchmarks/bench_select.py [--states 1000000] [--budget 10000]
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import sys
import tempfile
import time

import numpy as np
import pyarrow as pa

from curation.lake import Lake
from curation.select import run_select, select


def synthetic(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    giant = n // 10
    singles = int(0.3 * n)
    rest = n - giant - singles
    tail = (rng.pareto(1.1, rest) + 1).astype(np.int64) * 2
    tail = tail[np.cumsum(tail) <= rest]
    sizes = np.r_[np.ones(singles, np.int64), tail, [rest - tail.sum()], [giant]]
    sizes = sizes[sizes > 0]
    cid = np.repeat(np.arange(sizes.size, dtype=np.int64), sizes)[rng.permutation(n)]
    logs = np.arange(n) // 2000  # 2000 keyframes (≈17 min at 2 Hz) per log
    ts = 1_704_067_200_000_000 + logs * 10**10 + (np.arange(n) % 2000) * 500_000
    log_id = np.char.add("log", logs.astype(str).astype(object).astype(str))
    sid = np.char.add(np.char.add(log_id, "@"), ts.astype(str))
    return {"state_id": sid.astype(object), "log_id": log_id.astype(object), "timestamp_us": ts, "cluster_id": cid,
            "is_singleton": np.bincount(cid)[cid] == 1, "labeled": rng.random(n) < 0.10,
            "novelty": rng.random(n), "sizes": sizes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=1_000_000)
    ap.add_argument("--budget", type=int, default=10_000)
    ap.add_argument("--alpha", type=float, default=0.5)
    ap.add_argument("--beta", type=float, default=0.4)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    t0 = time.perf_counter()
    d = synthetic(args.states)
    gen_s = time.perf_counter() - t0
    sizes = d["sizes"]
    print(f"# bench_select — {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC")
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cpus, {platform.python_implementation()} "
          f"{platform.python_version()}, numpy {np.__version__}, pyarrow {pa.__version__}")
    print(f"states: {args.states:,}  clusters: {sizes.size:,} (singletons {(sizes == 1).sum():,}, largest "
          f"{sizes.max():,})  labeled: {int(d['labeled'].sum()):,}  generated in {gen_s:.1f} s")

    best = float("inf")
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        sel = select(d["state_id"], d["cluster_id"], d["is_singleton"], d["labeled"], args.budget, args.alpha,
                     args.beta, seed=0)
        best = min(best, time.perf_counter() - t0)
    print(f"select() B={args.budget:,} α={args.alpha} β={args.beta}: {best:.2f} s (best of {args.repeat}); "
          f"{sel.counts()}")

    with tempfile.TemporaryDirectory() as tmp:
        lake = Lake(tmp)
        n = args.states
        lake.write("trajectory_states", pa.table({
            "state_id": pa.array(d["state_id"], pa.string()), "log_id": pa.array(d["log_id"], pa.string()),
            "timestamp_us": d["timestamp_us"], "date": pa.array(np.full(n, 19723, np.int32)).cast(pa.date32()),
            "vehicle_id": pa.array(["v1"] * n), "cluster_id": d["cluster_id"],
            "cluster_size": d["sizes"][d["cluster_id"]], "is_singleton": d["is_singleton"], "novelty": d["novelty"],
        }))
        lab = np.flatnonzero(d["labeled"])
        lake.write("labels", pa.table({
            "state_id": pa.array(d["state_id"][lab], pa.string()),
            "labeled_at": pa.array(np.zeros(lab.size, np.int64)).cast(pa.timestamp("us", tz="UTC")),
            "source": pa.array(["import"] * lab.size), "run_id": pa.array(["bench"] * lab.size),
        }))
        t0 = time.perf_counter()
        s = run_select(lake, args.budget, args.alpha, args.beta, seed=0)
        total = time.perf_counter() - t0
        steps = ", ".join(f"{k} {v:.2f}" for k, v in s.timings.items() if k != "total_s")
        print(f"run_select() end to end: {total:.2f} s ({steps}); {s.segments:,} segments, "
              f"{s.segment_seconds / 3600:.1f} h of log to annotate")


if __name__ == "__main__":
    main()
