"""Scale benchmark: from-scratch clustering of N generated states, and incremental addition of a
"day" of new states to lakes of two sizes. Every case runs in its own process (peak RSS = that
process's ru_maxrss, which includes generating the data).

  PYTHONPATH=. python benchmarks/bench_cluster_scale.py                      # all cases
  PYTHONPATH=. python benchmarks/bench_cluster_scale.py --case scratch --n 1000000
  PYTHONPATH=. python benchmarks/bench_cluster_scale.py --case incr --n 500000 --add 100000
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np


def run_case(a):
    from curation.cluster.engine import ClusterConfig, cluster
    from curation.cluster.incremental import ClusterState, cluster_incremental
    from curation.cluster.testing import generate_states
    cluster(generate_states(3000, seed=0), 10.0, ClusterConfig(exact_max_states=100))  # JIT warm-up
    cfg = ClusterConfig()
    out = dict(case=a.case, n=a.n)
    if a.case == "scratch":
        z = generate_states(a.n, seed=a.seed)
        t0 = time.perf_counter()
        r = cluster(z, 10.0, cfg)
        out.update(seconds=time.perf_counter() - t0, report={k: v for k, v in r.report.items()})
    else:
        z = generate_states(a.n + a.add, seed=a.seed)
        z0, z1 = z[: a.n], z[a.n:]
        t0 = time.perf_counter()
        st = ClusterState.from_scratch(z0, 10.0, cfg)
        out["base_seconds"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        st2, rep = cluster_incremental(st, z1)
        out["add"] = a.add
        out["incremental_seconds"] = time.perf_counter() - t0
        out["incremental_report"] = {k: v for k, v in rep.items() if k != "recluster_report"}
        out["recluster_report"] = rep["recluster_report"]
        if a.compare:
            t0 = time.perf_counter()
            full = cluster(z, 10.0, cfg)
            out["scratch_seconds"] = time.perf_counter() - t0
            from sklearn.metrics import adjusted_rand_score
            s1 = np.bincount(full.labels)[full.labels] == 1
            s2 = np.bincount(st2.labels)[st2.labels] == 1
            out["ari_vs_scratch"] = float(adjusted_rand_score(full.labels, st2.labels))
            out["singleton_agree_vs_scratch"] = float((s1 == s2).mean())
            out["ids_kept_share"] = float((st2.ids[: a.n] == st.ids).mean())
            if a.perturb > 0:
                # the yardstick: a from-scratch run on the same states moved by N(0, perturb²)
                zp = z + np.random.default_rng(1000).normal(0.0, a.perturb, z.shape)
                fp = cluster(zp, 10.0, cfg)
                out["perturb_m"] = a.perturb
                out["ari_scratch_vs_perturbed_scratch"] = float(adjusted_rand_score(full.labels, fp.labels))
    out["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(json.dumps(out, default=float), flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", choices=["scratch", "incr", "all"], default="all")
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--add", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--compare", action="store_true", help="also run from scratch on the union and compare")
    ap.add_argument("--perturb", type=float, default=0.0,
                    help="with --compare: also compare the from-scratch run with one on the states moved by "
                         "N(0, perturb²) (metres), the spread that noise alone causes")
    ap.add_argument("--out", default=".bench/cluster_scale.jsonl")
    a = ap.parse_args()
    if a.case != "all":
        run_case(a)
        return
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    cases = [["--case", "scratch", "--n", "1000000"],
             ["--case", "incr", "--n", "500000", "--add", "100000", "--compare"],
             ["--case", "incr", "--n", "1000000", "--add", "100000"]]
    with open(a.out, "a") as f:
        for c in cases:
            res = subprocess.run([sys.executable, __file__, *c, "--seed", str(a.seed)], capture_output=True, text=True)
            line = res.stdout.strip().splitlines()[-1] if res.stdout.strip() else json.dumps({"case": c, "error": res.stderr[-2000:]})
            print(line, flush=True)
            f.write(line + "\n")


if __name__ == "__main__":
    main()
