"""How stable is exact UPGMA itself? Agreement of the exact reference with the exact reference on
the same states moved by a tiny random perturbation, next to the agreement of the engine's scale
mode (the only approximation) with the exact reference.

  PYTHONPATH=. python benchmarks/bench_cluster_stability.py --sizes 10000 20000 30000 --out docs/benchmarks/cluster_stability.md

For each set: the reference (matrix + fastcluster + fcluster) on z; the reference on
z + N(0, s²) for s in --perturb (metres in the state vector: a position offset per future point,
or the weighted scalars), with --perturb-seeds draws each; and the engine in scale mode forced on
(exact_max_states=500, scale_above=0, exact_max_edges=0, levels_max_pairs=0) at the snap radii in --scale-snap, with and without the
noise groups. ARI = adjusted Rand index against the unperturbed reference; "singletons" = share of
states whose singleton flag agrees.
"""
from __future__ import annotations

import argparse
import datetime as dt
import os

import numpy as np

from benchmarks._machine import commit, emit, machine
from benchmarks.bench_cluster_agreement import reference, stats
from curation.cluster.engine import ClusterConfig, cluster
from curation.cluster.testing import generate_states


def synth_states(n: int, seed: int) -> np.ndarray:
    """The first n state vectors (by state id) of a simulated lake sized for about 1.2 n states."""
    import tempfile
    from pathlib import Path

    import pyarrow.compute as pc

    from curation.cluster.distance import state_vectors
    from curation.cluster.stage import fut_array
    from curation.lake import Lake
    from curation.states import run_states
    from curation.synth import SynthConfig, synthesize

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "lake"
        synthesize(root, SynthConfig(vehicles=8, days=1, seed=seed, rows_target=int(9 * n)))
        run_states(root)
        t = Lake(root).read("trajectory_states", columns=["state_id", "fut_xy", "v", "a", "h"])
    t = t.take(pc.sort_indices(t.column("state_id")))
    z = state_vectors(fut_array(t.column("fut_xy"), t.num_rows), t.column("v").to_numpy(),
                      t.column("a").to_numpy(), t.column("h").to_numpy())
    if len(z) < n:
        raise SystemExit(f"the simulated lake has {len(z)} states, fewer than {n}")
    return np.ascontiguousarray(z[:n])


def smallest_flip(z: np.ndarray, ref: np.ndarray, tau: float, snap: float) -> list[str]:
    """Bisect the micro-clusters of radius ``snap`` τ: the fewest of them whose members, moved to
    their centroid, already change the exact partition (ARI < 0.999). Returns report lines."""
    from curation.cluster.engine import dedup, micro_clusters

    U, inv, w = dedup(z)
    leaf, R, _, rmax, _, _ = micro_clusters(U, w, snap * tau, 0.0)
    sl = leaf[inv]
    multi = np.flatnonzero(np.bincount(sl) > 1)
    cfg = ClusterConfig(tau=tau, exact_max_states=500, noise_sigma=0.0)   # exact mode

    def ari(blobs: np.ndarray) -> float:
        zz = z.copy()
        m = np.isin(sl, blobs)
        zz[m] = R[sl[m]]
        return stats(ref, cluster(zz, tau, cfg).labels)["ari"]

    lines = [f"- all {len(multi):,} micro-clusters of radius {snap:g} τ with ≥ 2 states snapped: ARI {ari(multi):.4f}"]
    cand = multi
    while len(cand) > 1:
        h1, h2 = cand[: len(cand) // 2], cand[len(cand) // 2:]
        if ari(h1) < 0.999:
            cand = h1
        elif ari(h2) < 0.999:
            cand = h2
        else:
            break
    mem = np.flatnonzero(np.isin(sl, cand))
    moved = np.linalg.norm((z[mem] - R[sl[mem]])[:, :24].reshape(len(mem), 12, 2), axis=2).mean(1)
    zz = z.copy(); zz[mem] = R[sl[mem]]
    st = stats(ref, cluster(zz, tau, cfg).labels)
    lines.append(f"- bisection: snapping only {len(cand)} micro-cluster(s), {len(mem)} of {len(z):,} states, each "
                 f"future point moved by {', '.join(f'{100 * x:.1f}' for x in moved)} cm on average: exact UPGMA's "
                 f"partition changes, ARI {st['ari']:.4f}, largest cluster {st['largest']} "
                 f"(unperturbed {int(np.bincount(ref).max())})")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10000, 20000, 30000])
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--source", choices=["generated", "synth"], default="generated",
                    help="generated: curation.cluster.testing.generate_states; synth: a simulated lake per size "
                         "(curation.synth -> curation.states, seed = --seed + size index, 8 vehicles x 1 day)")
    ap.add_argument("--perturb", type=float, nargs="+", default=[1e-4, 1e-3, 1e-2])
    ap.add_argument("--perturb-seeds", type=int, default=2)
    ap.add_argument("--scale-snap", type=float, nargs="+", default=[0.05, 0.1, 0.22])
    ap.add_argument("--tau", type=float, default=10.0)
    ap.add_argument("--bisect", type=float, default=None, metavar="SNAP",
                    help="also find, on the first size, the fewest micro-clusters of radius SNAP τ whose snapping "
                         "alone changes exact UPGMA's partition")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    cluster(generate_states(2000, seed=0), a.tau, ClusterConfig(exact_max_states=100))  # JIT warm-up
    lines = [
        "# Stability of exact UPGMA, and the scale mode against it",
        "",
        f"- command: `PYTHONPATH=. python benchmarks/bench_cluster_stability.py --sizes {' '.join(map(str, a.sizes))} "
        f"--seed {a.seed} --perturb {' '.join(f'{p:g}' for p in a.perturb)} --perturb-seeds {a.perturb_seeds} "
        f"--scale-snap {' '.join(f'{s:g}' for s in a.scale_snap)} --source {a.source}"
        + (f" --bisect {a.bisect:g}" if a.bisect is not None else "") + "`",
        f"- date: {dt.date.today().isoformat()}, commit {commit()}; machine: {machine()}; source `--source {a.source}`",
        (f"- states: `generate_states(n, seed={a.seed})` (3 cm position noise), τ = {a.tau:g}" if a.source == "generated"
         else f"- states: one simulated lake per size (`curation.synth`, 8 vehicles × 1 day, seed {a.seed} + size index, "
              f"rows sized for the states; `curation.states` builds them; the first n states by state id), τ = {a.tau:g}"),
        "",
        "| n | compared with the exact reference | ARI | singletons agree | largest cluster (reference) |",
        "|---|---|---:|---:|---:|",
    ]
    for q, n in enumerate(a.sizes):
        z = generate_states(n, seed=a.seed) if a.source == "generated" else synth_states(n, a.seed + q)
        ref = reference(z, a.tau)[0]
        largest = int(np.bincount(ref).max())
        for s in a.perturb:
            aris, sing, big = [], [], []
            for k in range(a.perturb_seeds):
                rng = np.random.default_rng(1000 + k)
                st = stats(ref, reference(z + rng.normal(0.0, s, z.shape), a.tau)[0])
                aris.append(st["ari"]); sing.append(st["singleton_agree"]); big.append(st["largest"])
            lines.append(f"| {n:,} | exact UPGMA on the states moved by N(0, ({s * 1000:g} mm)²), {a.perturb_seeds} draws | "
                         f"{min(aris):.4f}–{max(aris):.4f} | {100 * min(sing):.3f} % | "
                         f"{', '.join(map(str, big))} ({largest}) |")
            print(lines[-1], flush=True)
        for sf in a.scale_snap:
            for noise in (0.03, 0.0):
                cfg = ClusterConfig(tau=a.tau, exact_max_states=500, scale_above=0, exact_max_edges=0, levels_max_pairs=0, scale_snap_fraction=sf,
                                    noise_sigma=noise, max_edges=1e12)
                r = cluster(z, a.tau, cfg)
                st = stats(ref, r.labels)
                lines.append(f"| {n:,} | engine, scale mode, snap {sf:g} τ, noise groups {'on' if noise else 'off'} "
                             f"({r.report['points']:,} points) | {st['ari']:.4f} | {100 * st['singleton_agree']:.3f} % | "
                             f"{st['largest']} ({largest}) |")
                print(lines[-1], flush=True)
        if a.bisect is not None and q == 0:
            bis = smallest_flip(z, ref, a.tau, a.bisect)
            print("\n".join(bis), flush=True)
    if a.bisect is not None:
        lines += ["", f"Sensitivity of exact UPGMA on the {a.sizes[0]:,}-state set:", *bis]
    lines += ["", f"(medians are not needed: every number is a deterministic function of the seeds; "
                  f"load average at the end {os.getloadavg()[0]:.1f}.)"]
    emit(lines, a.out)


if __name__ == "__main__":
    main()
