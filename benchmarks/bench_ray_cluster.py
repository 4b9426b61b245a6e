"""Benchmark: clustering shards as Ray tasks with 1 and 2 workers, next to the local backend,
on the same generated states, in one run.

    PYTHONPATH=. python benchmarks/bench_ray_cluster.py --n 300000 --repeats 3 --out docs/benchmarks/ray_cluster.md

Per worker count a local Ray runtime is started (``ray.init(num_cpus=W)``) and warmed up; each
repeat clusters the same states with ``cluster(z, backend='ray')``. The labels are checked equal to
the local backend's. Reported: median wall time, per-phase medians (the phases the tasks run are
``neighbours``, ``exact_components`` and ``sparse_upgma``), and the speed-up.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics
import time

import numpy as np

from benchmarks._machine import commit, emit, machine
from curation.cluster.engine import ClusterConfig, cluster
from curation.cluster.testing import generate_states

PHASES = ("dedup", "micro_clusters", "neighbours", "components", "exact_components", "sparse_upgma")


def timed(z: np.ndarray, cfg: ClusterConfig, backend: str, repeats: int):
    walls, phases, res = [], {p: [] for p in PHASES}, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = cluster(z, cfg.tau, cfg, backend=backend)
        walls.append(time.perf_counter() - t0)
        for p in PHASES:
            phases[p].append(res.report["seconds"].get(p, 0.0))
    return walls, {p: statistics.median(v) for p, v in phases.items()}, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=300_000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    import ray

    z = generate_states(args.n, seed=args.seed)
    cfg = ClusterConfig()
    cluster(generate_states(3000, seed=1), cfg.tau, cfg)  # JIT warm-up
    rows = {}
    load0 = os.getloadavg()[0]
    walls, ph, local = timed(z, cfg, "local", args.repeats)
    rows["local (threads)"] = (walls, ph)
    for workers in (1, 2):
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        cluster(generate_states(3000, seed=1), cfg.tau, ClusterConfig(exact_max_states=300), backend="ray")
        walls, ph, res = timed(z, cfg, "ray", args.repeats)
        ray.shutdown()
        assert np.array_equal(res.labels, local.labels), "ray and local labels differ"
        rows[f"ray, {workers} worker{'s' if workers > 1 else ''}"] = (walls, ph)
    rep = local.report
    med = {k: statistics.median(v[0]) for k, v in rows.items()}
    lines = [
        "# Clustering shards on Ray: 1 vs 2 workers",
        "",
        f"- command: `PYTHONPATH=. python benchmarks/bench_ray_cluster.py --n {args.n} --repeats {args.repeats}`",
        f"- date: {dt.date.today().isoformat()}, commit {commit()}; machine: {machine()}; load average at start {load0:.1f}",
        f"- states: {args.n:,} generated (`generate_states`, seed {args.seed}); default config "
        f"({'scale mode' if rep['scale_mode'] else 'exact mode'}: {rep['points']:,} weighted points, "
        f"{rep['edges']:,} conservative edges, {rep['components']:,} components, largest {rep['largest_component']:,} states, "
        f"{rep['sparse_components']} sparse component(s), {rep['exact_reference_components']:,} exact-reference components)",
        "- labels identical on every backend (checked by the script)",
        "",
        "| backend | median s | " + " | ".join(PHASES) + " |",
        "|---|---:|" + "---:|" * len(PHASES),
    ]
    for k, (_walls, ph) in rows.items():
        lines.append(f"| {k} | {med[k]:.2f} | " + " | ".join(f"{ph[p]:.2f}" for p in PHASES) + " |")
    one, two = med["ray, 1 worker"], med["ray, 2 workers"]
    lines += ["", f"Speed-up of 2 Ray workers over 1: **{one / two:.2f}×**; local threads {med['local (threads)']:.2f} s.",
              "", "All repeats (s): " + "; ".join(f"{k}: {', '.join(f'{w:.2f}' for w in v[0])}" for k, v in rows.items())]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
