"""Exact UPGMA by levels on lakes too large for exact mode's memory: time, peak memory, equality with
exact mode where that still fits, and what the scale mode (the job's path before) lost there.

  PYTHONPATH=. python benchmarks/bench_cluster_levels.py --out docs/benchmarks/cluster_levels.md

Lakes: `generate_states(n, 11)` for each --sizes, and the demo lake (`curation demo`'s default
simulated lake, its trajectory-states). Each run is its own process (peak RSS is per process):
- job: `ClusterConfig()`, what `curation cluster` runs (exact by levels between 2e7 and 2e9
  estimated exact tau-pairs);
- exact mode: `ClusterConfig(exact_max_edges=1e12)`, every tau-pair held (about 45 bytes each),
  only where the estimate says it fits --exact-memory-gb;
- scale mode: `ClusterConfig(levels_max_pairs=0)`, the job's path above exact mode's pairs before levels.
With --forced-sizes, lakes above levels_max_pairs, where the job approximates: the job (scale mode)
against levels forced on (`ClusterConfig(levels_max_pairs=1e12)`), i.e. against exact UPGMA.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks._machine import commit, emit, machine

CACHE = Path(".bench/levels")
MODES = {
    "job": {},
    "exact": {"exact_max_edges": 1e12},
    "scale": {"levels_max_pairs": 0},
    "levels": {"levels_max_pairs": 1e12},
}


def _states(name: str) -> np.ndarray:
    CACHE.mkdir(parents=True, exist_ok=True)
    f = CACHE / f"{name}.npy"
    if f.exists():
        return np.load(f)
    if name == "demo":
        import tempfile

        import pyarrow.compute as pc

        from curation.cluster.distance import state_vectors
        from curation.cluster.stage import fut_array
        from curation.lake import Lake
        from curation.states import run_states
        from curation.synth import SynthConfig, synthesize

        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp) / "lake"
            synthesize(root, SynthConfig(vehicles=8, days=2, seed=0))   # `curation demo` defaults
            run_states(root)
            t = Lake(root).read("trajectory_states", columns=["state_id", "fut_xy", "v", "a", "h"])
        t = t.take(pc.sort_indices(t.column("state_id")))
        z = state_vectors(fut_array(t.column("fut_xy"), t.num_rows), t.column("v").to_numpy(),
                          t.column("a").to_numpy(), t.column("h").to_numpy())
    else:
        from curation.cluster.testing import generate_states

        z = generate_states(int(name.split("-")[1]), seed=11)
    np.save(f, z)
    return z


def one(name: str, mode: str) -> None:
    """Child process: cluster one lake in one mode; labels and a summary to the cache."""
    from curation.cluster.engine import ClusterConfig, cluster

    z = _states(name)
    cluster(z[:3000], 10.0, ClusterConfig(exact_max_states=100, scale_above=1000, exact_max_edges=1e4,
                                          max_edges=2e4))              # JIT warm-up of the levels path
    t0 = time.perf_counter()
    r = cluster(z, 10.0, ClusterConfig(**MODES[mode]))
    sec = time.perf_counter() - t0
    np.save(CACHE / f"{name}.{mode}.labels.npy", r.labels)
    rep = r.report
    out = dict(seconds=sec, rss=rep["peak_rss_bytes"], mode=rep.get("mode"), n=len(z), clusters=rep["clusters"],
               estimate=rep.get("exact_pairs_estimate"), edges=rep.get("edges"),
               sparse_edges=rep.get("sparse_edges"), points=rep.get("points"), snap=rep.get("snap_radius", 0) / 10.0,
               levels=[dict(cut=lv["cut"], nodes=lv["nodes"], edges=lv["edges"], clusters=lv["clusters"],
                            seconds=lv["seconds"]) for lv in rep.get("levels", [])],
               exact_states=int(r.exact.sum()), commit=commit(), date=dt.date.today().isoformat())
    (CACHE / f"{name}.{mode}.json").write_text(json.dumps(out))


def _run(name: str, mode: str, env: dict, cached: bool) -> None:
    if cached and (CACHE / f"{name}.{mode}.json").exists() and (CACHE / f"{name}.{mode}.labels.npy").exists():
        print(f"{name} {mode}: cached result", flush=True)
        return
    subprocess.run([sys.executable, __file__, "--one", name, mode], check=True, env=env)


def _level_rows(res: dict, what: str) -> list[str]:
    out = []
    for k, lv in enumerate(res["levels"]):
        s = lv["seconds"]
        out.append(f"| {res['n']:,} ({what}) | {k + 1} | {lv['cut'] / 10.0:.4f} τ | {lv['nodes']:,} | "
                   f"{lv['edges']:,} | {lv['clusters']:,} | {s['plan']:.1f} / {s['edges']:.1f} / {s['upgma']:.1f} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[100000, 200000, 300000])
    ap.add_argument("--forced-sizes", type=int, nargs="*", default=[],
                    help="generated lakes above levels_max_pairs: the job's scale mode against forced levels")
    ap.add_argument("--demo", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--exact-memory-gb", type=float, default=14.0,
                    help="run exact mode only where 45 bytes x the estimated tau-pairs fit this")
    ap.add_argument("--out", default=None)
    ap.add_argument("--cached", action="store_true",
                    help=f"reuse a run's result where {CACHE}/LAKE.MODE.json exists (from an earlier run of the same code)")
    ap.add_argument("--one", nargs=2, metavar=("LAKE", "MODE"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        one(*a.one)
        return
    from benchmarks.bench_cluster_agreement import stats

    names = [f"gen-{n}" for n in a.sizes] + (["demo"] if a.demo else [])
    forced = [f"gen-{n}" for n in a.forced_sizes]
    env = dict(os.environ, PYTHONPATH=".")
    results = {}
    for name in forced:
        _states(name)
        for mode in ("job", "levels"):
            _run(name, mode, env, a.cached)
            results[(name, mode)] = json.loads((CACHE / f"{name}.{mode}.json").read_text())
            print(name, mode, {k: v for k, v in results[(name, mode)].items() if k != "levels"}, flush=True)
    for name in names:
        _states(name)
        for mode in ("job", "exact", "scale"):
            if mode == "exact":
                est = results[(name, "job")]["estimate"] or 0.0
                if 45 * est > a.exact_memory_gb * 1e9:
                    continue
            _run(name, mode, env, a.cached)
            results[(name, mode)] = json.loads((CACHE / f"{name}.{mode}.json").read_text())
            print(name, mode, {k: v for k, v in results[(name, mode)].items() if k != "levels"}, flush=True)
    here = commit()
    earlier = sorted(f"{n} {m} ({r.get('commit', 'commit not recorded')}, {r.get('date', 'date not recorded')})"
                     for (n, m), r in results.items() if r.get("commit") != here)
    rows, level_rows, forced_rows = [], [], []
    for name in forced:
        job, lv = results[(name, "job")], results[(name, "levels")]
        st = stats(np.load(CACHE / f"{name}.levels.labels.npy"), np.load(CACHE / f"{name}.job.labels.npy"))
        forced_rows.append(f"| generated, seed 11 | {job['n']:,} | {job['estimate'] or 0:.3g} | {job['mode']}: {job['snap']:.3f} τ, "
                           f"{job['points']:,} points | {job['seconds']:.1f} s, {job['rss'] / 1e9:.2f} GB | "
                           f"{len(lv['levels'])} levels: {lv['seconds']:.1f} s, {lv['rss'] / 1e9:.2f} GB | "
                           f"**{st['ari']:.4f}** | {100 * st['singleton_agree']:.3f} % |")
        level_rows += _level_rows(lv, "generated, seed 11, levels forced")
    for name in names:
        job = results[(name, "job")]
        lab = np.load(CACHE / f"{name}.job.labels.npy")
        ex = results.get((name, "exact"))
        if ex:
            st = stats(np.load(CACHE / f"{name}.exact.labels.npy"), lab)
            same = "equal, state for state" if st["ari"] == 1.0 and st["singleton_agree"] == 1.0 \
                else f"ARI {st['ari']:.4f}"
            ex_cell = f"{ex['seconds']:.1f} s, {ex['rss'] / 1e9:.2f} GB; job {same}"
        else:
            ex_cell = f"not run (about {45 * (job['estimate'] or 0) / 1e9:.0f} GB)"
        sc = results[(name, "scale")]
        sst = stats(lab, np.load(CACHE / f"{name}.scale.labels.npy"))
        what = "demo lake (simulated)" if name == "demo" else "generated, seed 11"
        rows.append(f"| {what} | {job['n']:,} | {job['estimate']:.3g} | {job['mode']}: {len(job['levels'])} levels, "
                    f"≤ {job['edges']:,} pairs held | {job['seconds']:.1f} s | {job['rss'] / 1e9:.2f} GB | "
                    f"{job['clusters']:,} | {ex_cell} | {sc['seconds']:.1f} s, {sc['rss'] / 1e9:.2f} GB: "
                    f"ARI {sst['ari']:.4f}, singletons {100 * sst['singleton_agree']:.3f} % |")
        level_rows += _level_rows(job, what)
    cmd = (f"PYTHONPATH=. python benchmarks/bench_cluster_levels.py --sizes {' '.join(map(str, a.sizes))}"
           f"{'' if a.demo else ' --no-demo'}"
           f"{' --forced-sizes ' + ' '.join(map(str, a.forced_sizes)) if a.forced_sizes else ''}"
           f"{' --cached' if a.cached else ''}")
    lines = [
        "# Exact UPGMA by levels, where exact mode's memory runs out",
        "",
        f"- command: `{cmd}` (with the CLI's allocator settings: "
        "`GLIBC_TUNABLES=glibc.malloc.hugetlb=1:glibc.malloc.mmap_threshold=131072`)",
        f"- date: {dt.date.today().isoformat()}, commit {commit()}; machine: {machine()}",
        "- every run is its own process after a JIT warm-up; seconds are the `cluster()` call, RSS the process peak; "
        "τ = 10; one run each (the host is shared: compare within a row)",
        *([f"- reused from earlier runs (`--cached`): {', '.join(earlier)}"] if earlier else []),
        "- *job*: `ClusterConfig()`: exact by levels while the estimated exact τ-pairs are between 2·10⁷ and 2·10⁹ "
        "(decision 0003, step 1b), at most about 2·10⁷ node pairs per level; "
        "*exact mode*: `ClusterConfig(exact_max_edges=1e12)`, every τ-pair held; "
        "*scale mode*: `ClusterConfig(levels_max_pairs=0)`, what the job ran on these lakes before levels, "
        "compared with the job's (exact) partition",
        "",
    ]
    if rows:
        lines += [
            "| lake | states | exact τ-pairs (estimate) | job | job time | job peak RSS | clusters | exact mode | "
            "scale mode (before) |",
            "|---|---:|---:|---|---:|---:|---:|---|---|",
            *rows,
            "",
        ]
    if forced_rows:
        lines += [
            "## Where the job approximates: its scale mode against exact UPGMA (levels forced on)",
            "",
            "| lake | states | exact τ-pairs (estimate) | job | job time, peak RSS | exact (levels) | ARI | "
            "singletons agree |",
            "|---|---:|---:|---|---|---|---:|---:|",
            *forced_rows,
            "",
        ]
    lines += [
        "## The levels",
        "",
        "| lake | level | cut | nodes | node pairs | clusters after | plan / pairs, rows, sums / UPGMA (s) |",
        "|---|---:|---:|---:|---:|---:|---|",
        *level_rows,
    ]
    emit(lines, a.out)


if __name__ == "__main__":
    main()
