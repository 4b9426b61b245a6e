"""Speed of the engine vs the reference on the same states, rounds interleaved (the machine is
shared: each round times reference, engine-exact and engine-scale back to back; medians and the
median of per-round ratios are reported).

  PYTHONPATH=. python benchmarks/bench_cluster_speed.py --n 20000 --seed 11 --rounds 5

Reference = condensed matrix (numba, both cores) + fastcluster average linkage + fcluster.
Settings: ``default`` = the job's configuration (exact mode below 50k states: components up to 1,000
states through the reference, larger ones through the exact sparse UPGMA); ``exact`` = every
component above 500 states through the sparse UPGMA; ``scale-S`` = scale mode forced on.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

from curation.cluster.engine import ClusterConfig, cluster
from curation.cluster.testing import generate_states
from benchmarks.bench_cluster_agreement import reference, stats


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--scale-snap", type=float, default=0.1)
    a = ap.parse_args()
    z = generate_states(a.n, seed=a.seed)
    cfgs = {"default": ClusterConfig(),   # what `curation cluster` runs on a lake of this size
            "exact": ClusterConfig(exact_max_states=500),
            f"scale-{a.scale_snap:g}": ClusterConfig(exact_max_states=500, scale_above=0, exact_max_edges=0, levels_max_pairs=0, scale_snap_fraction=a.scale_snap)}
    for c in cfgs.values():
        cluster(generate_states(3000, seed=1), 10.0, c)      # JIT warm-up
    times = {"reference": [], **{k: [] for k in cfgs}}
    res = {}
    for _ in range(a.rounds):
        ref, _, tref = reference(z, 10.0)
        times["reference"].append(tref)
        for k, c in cfgs.items():
            t0 = time.perf_counter()
            r = cluster(z, 10.0, c)
            times[k].append(time.perf_counter() - t0)
            res[k] = stats(ref, r.labels)
    out = {"n": a.n, "seed": a.seed, "rounds": a.rounds,
           "median_s": {k: statistics.median(v) for k, v in times.items()},
           "speedup_median_of_rounds": {k: statistics.median([r / e for r, e in zip(times["reference"], times[k], strict=True)])
                                        for k in cfgs},
           "agreement": res, "all_s": times}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
