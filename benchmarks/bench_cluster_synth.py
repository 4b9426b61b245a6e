"""Agreement of the engine vs exact UPGMA on trajectory-states built from a simulated lake
(curation.synth -> curation.states), not from curation.cluster.testing.

  PYTHONPATH=. python benchmarks/bench_cluster_synth.py --vehicles 12 --max-states 20000
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from curation.cluster.distance import state_vectors
from curation.cluster.engine import ClusterConfig, cluster
from benchmarks.bench_cluster_agreement import reference, stats


def lake_states(lake: Path, vehicles: int, days: int, seed: int):
    from curation.synth import SynthConfig, synthesize
    from curation.states.build import build_states
    from curation.states.discover import discover
    if not (lake / "drive_logs").exists():
        synthesize(lake, SynthConfig(vehicles=vehicles, days=days, seed=seed))
    disc = discover(lake)
    files = [f for fs in disc.files.values() for f in fs]
    res = build_states(files, lake_root=lake)
    t = res.states
    names = t.column_names
    if "fut_x_1" in names:
        fut = np.stack([np.stack([t.column(f"fut_x_{i}").to_numpy(), t.column(f"fut_y_{i}").to_numpy()], -1)
                        for i in range(1, 13)], 1)
    else:
        flat = t.column("fut_xy").combine_chunks().flatten().flatten().to_numpy()
        fut = flat.reshape(t.num_rows, 12, 2)
    v = t.column("v").to_numpy(zero_copy_only=False)
    a = t.column("a").to_numpy(zero_copy_only=False)
    h = t.column("h").to_numpy(zero_copy_only=False)
    z = state_vectors(fut, v, a, h)
    ok = np.isfinite(z).all(1)
    return z[ok]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--lake", default=".bench/synth_lake_cluster")
    ap.add_argument("--vehicles", type=int, default=12)
    ap.add_argument("--days", type=int, default=1)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--max-states", type=int, default=20000)
    a = ap.parse_args()
    z = lake_states(Path(a.lake), a.vehicles, a.days, a.seed)
    if len(z) > a.max_states:
        z = z[np.random.default_rng(0).choice(len(z), a.max_states, replace=False)]
    stopped = float((np.abs(z[:, :24]).max(1) < 0.5).mean())
    ref, tmat, tref = reference(z, 10.0)
    out = dict(n=len(z), stopped_share=stopped, ref_s=tref, **{"ref_" + k: v for k, v in stats(ref, ref).items()})
    for name, cfg in {"default": ClusterConfig(exact_max_states=500),
                      "scale": ClusterConfig(exact_max_states=500, scale_above=0, exact_max_edges=0, levels_max_pairs=0, scale_snap_fraction=0.23)}.items():
        t0 = time.perf_counter()
        r = cluster(z, 10.0, cfg)
        out[name] = dict(seconds=time.perf_counter() - t0, snap_radius=r.report["snap_radius"], **stats(ref, r.labels))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
