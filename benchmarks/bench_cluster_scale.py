"""Scale benchmark: from-scratch clustering of N generated states with the batch engine
(``curation.cluster.engine.cluster``, the streaming summary's exact reference). Each run is its own
process (peak RSS = that process's ru_maxrss, which includes generating the data). Night-by-night
clustering of a growing lake is measured by bench_streaming.py.

  PYTHONPATH=. python benchmarks/bench_cluster_scale.py                 # 1M states
  PYTHONPATH=. python benchmarks/bench_cluster_scale.py --case scratch --n 500000
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time


def run_case(a: argparse.Namespace) -> None:
    from curation.cluster.engine import ClusterConfig, cluster
    from curation.cluster.testing import generate_states
    cluster(generate_states(3000, seed=0), 10.0, ClusterConfig(exact_max_states=100))  # JIT warm-up
    z = generate_states(a.n, seed=a.seed)
    t0 = time.perf_counter()
    r = cluster(z, 10.0, ClusterConfig())
    out = dict(case=a.case, n=a.n, seconds=time.perf_counter() - t0, report=dict(r.report),
               peak_rss_gb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20)
    print(json.dumps(out, default=float), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", choices=["scratch", "all"], default="all")
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--out", default=".bench/cluster_scale.jsonl")
    a = ap.parse_args()
    if a.case != "all":
        run_case(a)
        return
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "a") as f:
        c = ["--case", "scratch", "--n", str(a.n)]
        res = subprocess.run([sys.executable, __file__, *c, "--seed", str(a.seed)], capture_output=True, text=True)
        line = res.stdout.strip().splitlines()[-1] if res.stdout.strip() else json.dumps({"case": c, "error": res.stderr[-2000:]})
        print(line, flush=True)
        f.write(line + "\n")


if __name__ == "__main__":
    main()
