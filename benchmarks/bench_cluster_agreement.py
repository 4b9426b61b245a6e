"""Agreement and speed of the clustering engine vs exact UPGMA (fastcluster on the full matrix).

  PYTHONPATH=. python benchmarks/bench_cluster_agreement.py --sizes 10000 20000 30000 --seeds 11 12 13

The reference time includes computing the condensed distance matrix (numba, both cores).
The engine is forced onto its scalable path (exact_max_states small). Two engine settings:
  default  - ClusterConfig(exact_max_states=500): the settings used up to 50k states
  scale-S  - noise merging forced on and snap radius S*tau: what the density control does on
             large lakes (at 1M generated states it reaches S ~ 0.23)
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np
from sklearn.metrics import adjusted_rand_score

from curation.cluster.distance import condensed
from curation.cluster.engine import ClusterConfig, cluster
from curation.cluster.testing import generate_states


def reference(z, tau):
    import fastcluster
    from scipy.cluster.hierarchy import fcluster
    t0 = time.perf_counter()
    D = condensed(z)
    t1 = time.perf_counter()
    Z = fastcluster.linkage(D, method="average", preserve_input=False)
    del D
    lab = fcluster(Z, tau, criterion="distance") - 1
    t2 = time.perf_counter()
    return lab, t1 - t0, t2 - t0


def stats(ref, lab):
    s1 = np.bincount(ref)[ref] == 1
    s2 = np.bincount(lab)[lab] == 1
    return dict(ari=float(adjusted_rand_score(ref, lab)), singleton_agree=float((s1 == s2).mean()),
                clusters=int(lab.max() + 1), singletons=int(s2.sum()), largest=int(np.bincount(lab).max()))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[10000, 20000, 30000])
    ap.add_argument("--seeds", type=int, nargs="+", default=[11])
    ap.add_argument("--tau", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ref-repeats", type=int, default=1)
    ap.add_argument("--scale-snap", type=float, nargs="*", default=[0.1, 0.23],
                    help="snap fractions for the 'scale' settings (noise merging forced on): the radii "
                         "the density control reaches on large lakes (0.23 at 1M states)")
    ap.add_argument("--out", default=".bench/cluster_agreement.json")
    a = ap.parse_args()
    cluster(generate_states(2000, seed=0), a.tau, ClusterConfig(exact_max_states=100))  # JIT warm-up
    rows = []
    for n in a.sizes:
        for seed in a.seeds:
            z = generate_states(n, seed=seed)
            rt, rm = [], []
            for _ in range(a.ref_repeats):
                ref, tmat, tref = reference(z, a.tau)
                rt.append(tref); rm.append(tmat)
            rs = stats(ref, ref)
            settings = {"default": ClusterConfig(tau=a.tau, exact_max_states=500)}
            for sf in a.scale_snap:
                settings[f"scale-{sf:g}"] = ClusterConfig(tau=a.tau, exact_max_states=500, scale_above=0, exact_max_edges=0, levels_max_pairs=0,
                                                        scale_snap_fraction=sf)
            for name, cfg in settings.items():
                ts = []
                for _ in range(a.repeats):
                    t0 = time.perf_counter()
                    r = cluster(z, a.tau, cfg)
                    ts.append(time.perf_counter() - t0)
                st = stats(ref, r.labels)
                row = dict(n=n, seed=seed, setting=name, ref_s=statistics.median(rt),
                           ref_matrix_s=statistics.median(rm), engine_s=statistics.median(ts),
                           speedup=statistics.median(rt) / statistics.median(ts),
                           ref_clusters=rs["clusters"], ref_singletons=rs["singletons"],
                           ref_largest=rs["largest"], exact_states=int(r.exact.sum()),
                           points=r.report["points"], snap_radius=r.report["snap_radius"],
                           edges=r.report["edges"], **st)
                rows.append(row)
                print(json.dumps(row), flush=True)
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(dict(machine=platform.processor() or platform.machine(), cpus=os.cpu_count(),
                       date=time.strftime("%Y-%m-%d %H:%M"), rows=rows), f, indent=1)
    print("| n | seed | setting | ref s (matrix s) | engine s | speed-up | ARI | singleton agree | clusters ref/engine | singletons ref/engine | largest ref/engine |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['n']} | {r['seed']} | {r['setting']} | {r['ref_s']:.1f} ({r['ref_matrix_s']:.1f}) | {r['engine_s']:.2f} | "
              f"{r['speedup']:.1f}x | {r['ari']:.4f} | {100 * r['singleton_agree']:.2f} % | {r['ref_clusters']}/{r['clusters']} | "
              f"{r['ref_singletons']}/{r['singletons']} | {r['ref_largest']}/{r['largest']} |")


if __name__ == "__main__":
    main()
