"""Agreement with exact UPGMA under memory budgets over many lakes: the job's exact levels and its scale
mode, next to the agreement of exact UPGMA with itself on the same states moved by 1 mm.

  PYTHONPATH=. python benchmarks/bench_cluster_lakes.py --out docs/benchmarks/cluster_lakes.md

Per lake (every size x seed; `--source generated`: `generate_states(n, seed)`; `--source synth`: the
first n states of a simulated lake, `curation.synth` with that seed, built by `curation.states`):
- the reference: the condensed matrix, fastcluster average linkage, fcluster at tau;
- the engine's exact mode on the same states (a check: it must equal the reference);
- the yardstick: the engine's exact mode on the states moved by N(0, (1 mm)^2), --draws draws;
- the job under an edge budget (max_edges = each of --budgets, exact tau-pairs over budget): exact by
  levels (checked here against the reference like every setting);
- the engine with its scale mode forced on (scale_above=0, exact_max_edges=0, levels_max_pairs=0, exact_max_states=500) under an edge
  budget (max_edges = each of --budgets): the density control picks the snap radius, with the
  noise groups as a fallback (the default) and with them always on (the behaviour before);
- the engine at the fixed snap radius the density control gives a 1M-state lake (--snap, in tau).

A summary per setting: lakes with ARI >= 0.99, the median and the lowest ARI, the lowest share of
states whose singleton flag agrees.
"""
from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics

import numpy as np

from benchmarks._machine import commit, emit, machine
from benchmarks.bench_cluster_agreement import reference, stats
from benchmarks.bench_cluster_stability import synth_states
from curation.cluster.engine import ClusterConfig, cluster
from curation.cluster.testing import generate_states


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10000, 20000, 30000])
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13])
    ap.add_argument("--source", choices=["generated", "synth"], default="generated")
    ap.add_argument("--budgets", type=float, nargs="+", default=[3e5, 1e6, 3e6])
    ap.add_argument("--snap", type=float, default=0.22)
    ap.add_argument("--draws", type=int, default=2)
    ap.add_argument("--perturb", type=float, default=1e-3, help="yardstick noise, metres (default 1 mm)")
    ap.add_argument("--tau", type=float, default=10.0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    tau = a.tau
    exact_cfg = ClusterConfig(tau=tau, exact_max_states=500)
    cluster(generate_states(2000, seed=0), tau, ClusterConfig(exact_max_states=100))  # JIT warm-up
    settings: dict[str, ClusterConfig] = {}
    for b in a.budgets:
        # what the job does when its exact tau-pairs exceed the memory budget: exact by levels
        settings[f"budget {b:.0e}, job: exact by levels"] = ClusterConfig(
            tau=tau, exact_max_states=500, scale_above=0, exact_max_edges=0, max_edges=b)
    for b in a.budgets:
        for mode in ("fallback", "always"):
            settings[f"budget {b:.0e}, noise groups {mode}"] = ClusterConfig(
                tau=tau, exact_max_states=500, scale_above=0, exact_max_edges=0, levels_max_pairs=0, max_edges=b, noise_groups=mode)
    for mode in ("fallback", "always"):
        settings[f"snap {a.snap:g} τ, noise groups {mode}"] = ClusterConfig(
            tau=tau, exact_max_states=500, scale_above=0, exact_max_edges=0, levels_max_pairs=0, scale_snap_fraction=a.snap, max_edges=1e12,
            noise_groups=mode)
    yard = f"exact, states moved {a.perturb * 1000:g} mm"
    results: dict[str, list[tuple[float, float]]] = {"job default": [], yard: []}
    results.update({k: [] for k in settings})
    rows = []
    for n in a.sizes:
        for seed in a.seeds:
            z = generate_states(n, seed=seed) if a.source == "generated" else synth_states(n, seed)
            ref = reference(z, tau)[0]
            check = stats(ref, cluster(z, tau, exact_cfg).labels)
            if check["ari"] != 1.0 or check["singleton_agree"] != 1.0:
                raise SystemExit(f"n={n} seed={seed}: exact mode differs from the reference: {check}")
            largest = int(np.bincount(ref).max())
            job = cluster(z, tau, ClusterConfig(tau=tau))   # what `curation cluster` runs on this lake
            st = stats(ref, job.labels)
            rows.append(f"| {n:,} | {seed} | job default (`ClusterConfig()`): "
                        f"{'scale mode' if job.report['scale_mode'] else 'exact mode'} | – | "
                        f"{job.report.get('points', 0):,} / {job.report.get('edges', 0):,} | {st['ari']:.4f} | "
                        f"{100 * st['singleton_agree']:.3f} % | {st['largest']} ({largest}) |")
            print(rows[-1], flush=True)
            results["job default"].append((st["ari"], st["singleton_agree"]))
            for k in range(a.draws):
                zp = z + np.random.default_rng(1000 + k).normal(0.0, a.perturb, z.shape)
                st = stats(ref, cluster(zp, tau, exact_cfg).labels)
                results[yard].append((st["ari"], st["singleton_agree"]))
                rows.append(f"| {n:,} | {seed} | {yard}, draw {k + 1} | – | – | {st['ari']:.4f} | "
                            f"{100 * st['singleton_agree']:.3f} % | {st['largest']} ({largest}) |")
                print(rows[-1], flush=True)
            for name, cfg in settings.items():
                r = cluster(z, tau, cfg)
                st = stats(ref, r.labels)
                results[name].append((st["ari"], st["singleton_agree"]))
                rep = r.report
                if rep.get("mode") == "levels":
                    used = f"exact, {len(rep['levels'])} levels"
                    held = f"{rep['points']:,} / {rep['edges']:,} (largest level)"
                else:
                    used = (f"{rep['snap_radius'] / tau:.3f} τ, "
                            f"{'noise groups' if rep['noise_groups'] else 'no noise groups'}")
                    held = f"{rep['points']:,} / {rep.get('sparse_edges', 0):,}"
                rows.append(f"| {n:,} | {seed} | {name} | {used} | {held} | {st['ari']:.4f} | "
                            f"{100 * st['singleton_agree']:.3f} % | {st['largest']} ({largest}) |")
                print(rows[-1], flush=True)
    lakes = len(a.sizes) * len(a.seeds)
    cmd = (f"PYTHONPATH=. python benchmarks/bench_cluster_lakes.py --sizes {' '.join(map(str, a.sizes))} "
           f"--seeds {' '.join(map(str, a.seeds))} --budgets {' '.join(f'{b:g}' for b in a.budgets)} "
           f"--snap {a.snap:g} --draws {a.draws} --source {a.source}")
    what = "generated" if a.source == "generated" else "simulated"
    lines = [
        f"# Agreement with exact UPGMA under memory budgets, over many {what} lakes",
        "",
        f"- command: `{cmd}`",
        f"- date: {dt.date.today().isoformat()}, commit {commit()}; machine: {machine()}; "
        f"load average at the end {os.getloadavg()[0]:.1f}",
        (f"- lakes: `generate_states(n, seed)` for n in {', '.join(f'{n:,}' for n in a.sizes)} and seed in "
         f"{', '.join(map(str, a.seeds))} ({lakes} lakes, 3 cm position noise), τ = {tau:g}" if a.source == "generated"
         else f"- lakes: the first n states (by state id) of a simulated lake (`curation.synth`, 8 vehicles × 1 day, "
              f"GPS noise 3 cm correlated over 5 s, rows sized for the states; `curation.states` builds them) for n in "
              f"{', '.join(f'{n:,}' for n in a.sizes)} and seed in {', '.join(map(str, a.seeds))} ({lakes} lakes), "
              f"τ = {tau:g}"),
        "- reference: condensed matrix + fastcluster average linkage + fcluster at τ. The engine's exact mode "
        "equalled it state for state on every lake (checked in the run), so the yardstick rows use it.",
        "- *budget B, job: exact by levels*: what the job does when the lake's exact τ-pairs exceed its memory "
        "budget (`ClusterConfig(exact_max_states=500, scale_above=0, exact_max_edges=0, max_edges=B)`): exact UPGMA "
        "cut level by level, at most about B node pairs held per level (decision 0003, step 1b).",
        "- scale mode forced on (what the job does above `levels_max_pairs`, 2·10⁹ exact τ-pairs): "
        "`ClusterConfig(exact_max_states=500, scale_above=0, exact_max_edges=0, levels_max_pairs=0, ...)`. *budget B*: the "
        "density control picks the snap radius for at most B estimated τ-pairs (a 1M-state lake has "
        "B = 20M); *snap S τ*: the radius the density control gives a 1M-state lake, fixed.",
        "",
        "## Summary",
        "",
        f"| setting | lakes with ARI ≥ 0.99 (of {lakes}) | median ARI | lowest ARI | lowest singleton agreement |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, res in results.items():
        aris = [x for x, _ in res]
        sing = [y for _, y in res]
        count = sum(x >= 0.99 for x in aris)
        of = f" (of {len(aris)} draws)" if name == yard else ""
        lines.append(f"| {name} | {count}{of} | {statistics.median(aris):.4f} | {min(aris):.4f} | "
                     f"{100 * min(sing):.3f} % |")
    lines += [
        "",
        "## Per lake",
        "",
        "| n | seed | setting | radius used | points / pairs held | ARI | singletons agree | largest (reference) |",
        "|---|---|---|---|---|---:|---:|---:|",
        *rows,
        "",
        "(Every number is a deterministic function of the seeds; no timings are reported.)",
    ]
    emit(lines, a.out)


if __name__ == "__main__":
    main()
