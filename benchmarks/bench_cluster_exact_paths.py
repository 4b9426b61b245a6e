"""The two exact paths above 50k states, on the same lakes in one process: exact mode (every exact
tau-pair held) against exact by levels (about ``max_edges`` node pairs per level). This sets the
default of ``exact_max_edges``, where the job switches from the first to the second.

  PYTHONPATH=. python benchmarks/bench_cluster_exact_paths.py --generated 70000 \
      --sumo 20:1:11 --sumo-first 90000 --out docs/benchmarks/cluster_exact_paths.md

Lakes: ``generate_states(n, 11)`` for each --generated n; for each --sumo VEHICLES:HOURS:SEED a lake
simulated by SUMO on its example city grid (``curation synth --engine sumo``; needs the optional
``eclipse-sumo`` package), its trajectory-states built by the states stage, and with --sumo-first
also its first N states (by state id). Each lake: a JIT warm-up, then --rounds interleaved rounds
of both paths; seconds are the ``cluster()`` call; the partitions must be equal.
"""
from __future__ import annotations

import argparse
import datetime as dt
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks._machine import commit, emit, machine


def _sumo_states(spec: str, work: Path) -> np.ndarray:
    import pyarrow.compute as pc

    from curation.cluster.distance import state_vectors
    from curation.cluster.stage import fut_array
    from curation.lake import Lake
    from curation.states import run_states
    from curation.synth.sumo_engine import example_network, simulate_sumo

    veh, hours, seed = spec.split(":")
    net = example_network(work / "grid.net.xml", seed=int(seed))
    lake = work / f"sumo-{veh}-{hours}-{seed}"
    simulate_sumo(lake, net, vehicles=int(veh), days=1, seed=int(seed), hours_per_day=float(hours))
    run_states(lake)
    t = Lake(lake).read("trajectory_states", columns=["state_id", "fut_xy", "v", "a", "h"])
    t = t.take(pc.sort_indices(t.column("state_id")))
    return state_vectors(fut_array(t.column("fut_xy"), t.num_rows), t.column("v").to_numpy(),
                         t.column("a").to_numpy(), t.column("h").to_numpy())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--generated", type=int, nargs="*", default=[70000])
    ap.add_argument("--sumo", nargs="*", default=[], metavar="VEHICLES:HOURS:SEED")
    ap.add_argument("--sumo-first", type=int, nargs="*", default=[], metavar="N")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    from benchmarks.bench_cluster_agreement import stats
    from curation.cluster.engine import ClusterConfig, cluster
    from curation.cluster.testing import generate_states

    lakes: list[tuple[str, np.ndarray]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for spec in a.sumo:
            z = _sumo_states(spec, Path(tmp))
            veh, hours, seed = spec.split(":")
            lakes.append((f"SUMO city grid, {veh} vehicles, {hours} h, seed {seed}", z))
            for k in a.sumo_first:
                if k < len(z):
                    lakes.append((f"the same, first {k:,} states", z[:k]))
    lakes += [("generated, seed 11", generate_states(n, seed=11)) for n in a.generated]
    paths = {"exact mode": ClusterConfig(scale_above=0, exact_max_edges=1e12),
             "levels": ClusterConfig(scale_above=0, exact_max_edges=0)}
    z0 = lakes[0][1]
    cluster(z0[:3000], 10.0, ClusterConfig(exact_max_states=100, scale_above=1000, exact_max_edges=1e4, max_edges=2e4))
    cluster(z0[:3000], 10.0, ClusterConfig())
    rows = []
    for what, z in lakes:
        sec = {k: [] for k in paths}
        res = {}
        for _ in range(a.rounds):
            for name, cfg in paths.items():
                t0 = time.perf_counter()
                res[name] = cluster(z, 10.0, cfg)
                sec[name].append(time.perf_counter() - t0)
                print(what, len(z), name, f"{sec[name][-1]:.1f} s", flush=True)
        st = stats(res["exact mode"].labels, res["levels"].labels)
        same = st["ari"] == 1.0 and st["singleton_agree"] == 1.0
        ex, lv = res["exact mode"].report, res["levels"].report
        med = {k: float(np.median(v)) for k, v in sec.items()}
        rows.append(f"| {what} | {len(z):,} | {ex['exact_pairs_estimate']:.3g} | "
                    f"{ex['largest_component']:,} of {ex['components']:,} | "
                    f"{' / '.join(f'{s:.1f}' for s in sec['exact mode'])} | "
                    f"{len(lv['levels'])}: {' / '.join(f'{s:.1f}' for s in sec['levels'])} | "
                    f"**{med['exact mode'] / med['levels']:.2f}×** | {'equal' if same else 'ARI %.4f' % st['ari']} |")
    cmd = ("PYTHONPATH=. python benchmarks/bench_cluster_exact_paths.py"
           + (f" --generated {' '.join(map(str, a.generated))}" if a.generated else "")
           + (f" --sumo {' '.join(a.sumo)}" if a.sumo else "")
           + (f" --sumo-first {' '.join(map(str, a.sumo_first))}" if a.sumo_first else "")
           + f" --rounds {a.rounds}")
    emit([
        "# The two exact paths above 50k states: every τ-pair held, or by levels",
        "",
        f"- command: `{cmd}` (with the CLI's allocator settings: "
        "`GLIBC_TUNABLES=glibc.malloc.hugetlb=1:glibc.malloc.mmap_threshold=131072`)",
        f"- date: {dt.date.today().isoformat()}, commit {commit()}; machine: {machine()}",
        "- one process, a JIT warm-up, then the rounds interleaved; seconds are the `cluster()` call; τ = 10",
        "- *exact mode*: `ClusterConfig(scale_above=0, exact_max_edges=1e12)`; *levels*: "
        "`ClusterConfig(scale_above=0, exact_max_edges=0)` (about 2·10⁷ node pairs per level)",
        "",
        "| lake | states | exact τ-pairs (estimate) | largest τ-component (of components) | exact mode (s) | "
        "levels: count, seconds | exact mode / levels (medians) | partitions |",
        "|---|---:|---:|---:|---|---|---:|---|",
        *rows,
    ], a.out)


if __name__ == "__main__":
    main()
