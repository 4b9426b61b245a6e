"""Benchmark: tagging 1M trajectory-states (SPEC §5) and the accuracy of the typicality search.

    python benchmarks/bench_tags.py                       # 1M states, 10 % labeled
    python benchmarks/bench_tags.py --n 200000 --out docs/benchmarks/tagging.md

States come from ``curation.cluster.testing.generate_states`` (kinematic rollouts with stopped,
turning, accelerating vehicles and GPS noise). Cluster ids: a coarse quantisation of the state
vector (a stand-in with a realistic count and size distribution; tagging cost depends on the number
of clusters and familiar centroids, not on how they were found). Timed: ``compute_tags``
(is_novel + exact novelty) and ``typicality`` (K = 20), median of repeats. Accuracy: typicality on
a 20k subset against exact K-nearest neighbours under the SPEC §3 distance (full matrix).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics
import time
from pathlib import Path

import numpy as np

from _machine import emit, machine

from curation.cluster.distance import pairwise
from curation.cluster.testing import generate_states
from curation.tag import TYPICALITY_K, compute_tags, typicality


def fake_clusters(z: np.ndarray, cell_m: float = 6.0) -> np.ndarray:
    """Cluster ids from quantising the 2-s, 4-s and 6-s future points and the speed."""
    key = np.floor(np.c_[z[:, [6, 7, 14, 15, 22, 23]] / cell_m, z[:, 25] * 40 / 5.0]).astype(np.int64)
    _, ids = np.unique(key, axis=0, return_inverse=True)
    return ids.ravel()


def end_to_end(z: np.ndarray, ids: np.ndarray, labeled: np.ndarray) -> str:
    """Write the states as a trajectory_states Delta table (+ labels), then time ``run_tag``."""
    import tempfile

    import pyarrow as pa

    from curation.lake import Lake
    from curation.tag import run_tag

    n = len(z)
    root = Path(tempfile.mkdtemp(prefix="bench-tags-"))
    lake = Lake(root)
    flat = pa.array(np.ascontiguousarray(z[:, :24]).reshape(-1))
    inner = pa.ListArray.from_arrays(pa.array(np.arange(0, 24 * n + 1, 2, dtype=np.int32)), flat)
    fut = pa.ListArray.from_arrays(pa.array(np.arange(0, 12 * n + 1, 12, dtype=np.int32)), inner)
    sid = pa.array([f"log{i // 5000:05d}@{i}" for i in range(n)])
    days = (np.arange(n) * 30 // n).astype(np.int32)
    _, inv, cnt = np.unique(ids, return_inverse=True, return_counts=True)
    t = pa.table({
        "state_id": sid, "date": pa.array(days + 19_700, pa.int32()).cast(pa.date32()),
        "log_id": pa.array([f"log{i // 5000:05d}" for i in range(n)]), "timestamp_us": pa.array(np.arange(n) * 500_000),
        "v": z[:, 25] * 40, "a": z[:, 24] * 20, "h": z[:, 26], "fut_xy": fut, "past_xy": fut,
        "cluster_id": pa.array(ids, pa.int64()), "cluster_size": pa.array(cnt[inv.ravel()], pa.int64()),
        "is_singleton": pa.array(cnt[inv.ravel()] == 1),
    })
    lake.write("trajectory_states", t)
    lake.write("labels", pa.table({"state_id": sid.filter(pa.array(labeled)),
                                   "labeled_at": pa.array([dt.datetime.now(dt.UTC)] * int(labeled.sum()),
                                                          pa.timestamp("us", tz="UTC")),
                                   "source": pa.array(["import"] * int(labeled.sum())),
                                   "run_id": pa.array(["bench"] * int(labeled.sum()))}))
    t0 = time.perf_counter()
    s = run_tag(lake)
    total = time.perf_counter() - t0
    return (f"End to end, `run_tag` (what runs when labels change: is_novel and novelty; typicality is computed with "
            f"the clusters) on a {n:,}-state Delta lake in 30 date partitions (read, tag, rewrite the changed "
            f"partitions in one commit): **{total:.1f} s** ({', '.join(f'{k} {v:.1f} s' for k, v in s.timings.items())}).")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--labeled", type=float, default=0.10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--end-to-end", action="store_true",
                    help="also time `run_tag` on a Delta lake of these states (read, tag, rewrite)")
    args = ap.parse_args()

    load0 = os.getloadavg()[0]
    z = generate_states(args.n, seed=3)
    z = z[0] if isinstance(z, tuple) else z
    ids = fake_clusters(z)
    rng = np.random.default_rng(0)
    labeled = np.zeros(args.n, bool)
    labeled[rng.choice(args.n, int(args.labeled * args.n), replace=False)] = True
    t_tags, t_typ = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        tags = compute_tags(z, ids, labeled)
        t_tags.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        typicality(z)
        t_typ.append(time.perf_counter() - t0)
    _, sizes = np.unique(ids, return_counts=True)

    # accuracy of the neighbour search on a subset, against the exact K nearest under d
    m = min(20_000, args.n)
    sub = z[rng.choice(args.n, m, replace=False)]
    approx = typicality(sub)
    d = pairwise(sub)
    np.fill_diagonal(d, np.inf)
    d.partition(TYPICALITY_K, axis=1)
    exact = 1.0 / np.sort(d[:, :TYPICALITY_K], axis=1).mean(axis=1)
    rel = np.abs(approx - exact) / exact
    rank = np.corrcoef(np.argsort(np.argsort(approx)), np.argsort(np.argsort(exact)))[0, 1]

    lines = [
        "# Tagging: speed and typicality accuracy",
        "",
        f"- command: `python benchmarks/bench_tags.py --n {args.n}`",
        f"- date: {dt.date.today().isoformat()}; machine: {machine()}; 1-minute load average at the start: "
        f"{load0:.2f}",
        f"- states: {args.n:,}; clusters: {len(sizes):,} (singletons {int((sizes == 1).sum()):,}, largest "
        f"{int(sizes.max()):,}); labeled: {int(labeled.sum()):,}; familiar clusters: {tags.familiar_clusters:,}",
        "",
        "| step | median s |",
        "|---|---:|",
        f"| `compute_tags` (is_novel, exact novelty to the nearest familiar centroid) | {statistics.median(t_tags):.2f} |",
        f"| `typicality` (K = {TYPICALITY_K}) | {statistics.median(t_typ):.2f} |",
        f"| total | {statistics.median(t_tags) + statistics.median(t_typ):.2f} |",
        "",
        f"Typicality against exact {TYPICALITY_K}-nearest neighbours (full distance matrix) on {m:,} states: "
        f"median relative error {np.median(rel):.4f}, 95th percentile {np.quantile(rel, 0.95):.4f}, "
        f"max {rel.max():.4f}; Spearman rank correlation {rank:.4f}.",
    ]
    if args.end_to_end:
        lines += ["", end_to_end(z, ids, labeled)]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
