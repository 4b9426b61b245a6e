"""Benchmark: how close is the streaming clustering to exact UPGMA, and does the order of nights matter?

    python benchmarks/bench_streaming_quality.py --sizes 10000 30000 100000 300000 --out docs/benchmarks/streaming_quality.md

For each simulated lake (the first n states of a generated fleet-day, bench_cluster_stability's
``synth_states``):

- **exact**: exact UPGMA cut at τ — the matrix reference (fastcluster) up to ``--matrix-max``
  states, above it the engine's exact paths (sparse exact, or exact by levels; ``cluster()`` with
  its default budgets, every state's ``exact`` flag checked);
- **exact, 1 mm**: the same on the states moved by N(0, (1 mm)²) per coordinate (``--noise-seeds``
  draws): exact UPGMA's own band of agreement with itself;
- **streaming (job)**: what ``curation cluster`` computes with the default ``StreamConfig`` (exact
  summary while it fits, else micro-clusters of radius 0.1 τ), the lake in one night;
- **streaming 0.1 τ**: the summary forced to its approximate resolution (what every lake past the
  exact budget runs at, at any size: the summary never coarsens further), all at once;
- **grouped**: the 0.1 τ summary grouped at ``--group`` τ for the linkage, as the nightly job's
  runs do once the summary's pairs exceed ``max_pairs`` (the runs record their grouping radius);
- **nights**: the same states arriving in ``--nights`` nights (consecutive slices), absorbed night by
  night and linked once at the end, against exact and against the all-at-once run;
- **nightly**: as the job runs them — the clusters formed every night, from night 2 on by the
  incremental linkage (the previous clusters as blobs plus the night's new micro-clusters),
  against exact and against the all-at-once run.

ARI = adjusted Rand index against exact; "singletons" = share of states whose singleton flag agrees.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from benchmarks._machine import commit, emit, machine
from benchmarks.bench_cluster_agreement import reference, stats
from benchmarks.bench_cluster_stability import synth_states
from curation.cluster import StreamConfig
from curation.cluster.engine import ClusterConfig, cluster
from curation.cluster.summary import Summary, absorb_within_budget, cluster_summary, cluster_summary_incremental


def exact(z: np.ndarray, tau: float, matrix_max: int) -> tuple[np.ndarray, str, float]:
    t0 = time.perf_counter()
    if len(z) <= matrix_max:
        lab, _, _ = reference(z, tau)
        return lab, "matrix", time.perf_counter() - t0
    r = cluster(z, tau, ClusterConfig(tau=tau))
    if not r.exact.all():
        raise SystemExit(f"the engine could not cluster {len(z)} states exactly (mode {r.report.get('mode')})")
    return r.labels, str(r.report.get("mode", "exact")), time.perf_counter() - t0


def stream(z: np.ndarray, cfg: StreamConfig, nights: int = 1, group: float | None = None,
           nightly_linkage: bool = False) -> tuple[np.ndarray, dict]:
    """Labels of the streaming path on z arriving in ``nights`` consecutive slices. With
    ``nightly_linkage`` the clusters are formed every night as ``curation cluster`` forms them
    (cfg.linkage: 'incremental' continues from the previous night's clusters once the summary is
    approximate); else once, over the final summary."""
    t0 = time.perf_counter()
    s = Summary.empty(0.0)
    micro: list[np.ndarray] = []
    ids = np.arange(len(z)).astype(str).astype(object)
    lab = np.zeros(0, np.int64)
    incremental = 0
    for part in np.array_split(np.arange(len(z)), nights):
        m_before = s.m
        s, mic, _, remap = absorb_within_budget(s, z[part], np.zeros(len(part), np.int32), ids[part], cfg)
        if remap is not None:
            micro = [remap[m] for m in micro]
        micro.append(mic)
        if not nightly_linkage:
            continue
        if cfg.linkage == "incremental" and remap is None and s.radius > 0 and m_before > 0:
            prev = np.full(s.m, -1, np.int64)
            prev[:m_before] = lab
            lab, rep = cluster_summary_incremental(s, prev, cfg.tau, max_pairs=cfg.max_pairs,
                                                   blob_min_states=cfg.blob_min_states)
            incremental += 1
        else:
            lab, rep = cluster_summary(s, cfg.tau, max_pairs=cfg.max_pairs)
    if not nightly_linkage:
        lab, rep = cluster_summary(s, cfg.tau, max_pairs=cfg.max_pairs, group_radius=group)
    out = lab[np.concatenate(micro)]
    return out, {"micro_clusters": s.m, "radius": s.radius, "exact": rep.exact, "macro_radius": rep.macro_radius,
                 "pairs": rep.pairs, "incremental_nights": incremental, "seconds": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 30_000, 100_000, 300_000])
    ap.add_argument("--seed", type=int, default=31)
    ap.add_argument("--noise-seeds", type=int, default=2)
    ap.add_argument("--noise-m", type=float, default=1e-3)
    ap.add_argument("--nights", type=int, default=5)
    ap.add_argument("--matrix-max", type=int, default=40_000)
    ap.add_argument("--tau", type=float, default=10.0)
    ap.add_argument("--group", type=float, default=0.3, help="grouping radius of the 'grouped' variant, in tau")
    ap.add_argument("--json", type=Path, default=Path(".bench/streaming_quality.json"))
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    a.json.parent.mkdir(parents=True, exist_ok=True)
    done = json.loads(a.json.read_text()) if a.json.exists() else {}
    job = StreamConfig(tau=a.tau)
    forced = StreamConfig(tau=a.tau, exact_max_states=0, exact_max_pairs=0)
    for n in a.sizes:
        key = f"{n}-{a.seed}"
        if key in done and done[key].get("nightly", {}).get("blob_min_states") == forced.blob_min_states:
            continue
        z = synth_states(n, a.seed)
        ref_file = a.json.with_name(f"{a.json.stem}-ref-{key}.npy")
        if key in done and ref_file.exists():
            ref = np.load(ref_file)
        else:
            ref, path, ref_s = exact(z, a.tau, a.matrix_max)
            np.save(ref_file, ref)
        if key not in done:
            band = []
            for k in range(a.noise_seeds):
                rng = np.random.default_rng(1000 + k)
                lab, _, _ = exact(z + rng.normal(0.0, a.noise_m, z.shape), a.tau, a.matrix_max)
                band.append(stats(ref, lab))
            j_lab, j_rep = stream(z, job)
            f_lab, f_rep = stream(z, forced)
            n_lab, n_rep = stream(z, forced, a.nights)
            done[key] = {"n": n, "seed": a.seed, "exact_path": path, "exact_s": ref_s, "band": band,
                         "job": stats(ref, j_lab) | j_rep, "forced": stats(ref, f_lab) | f_rep,
                         "nights": stats(ref, n_lab) | n_rep, "nights_vs_once": stats(f_lab, n_lab),
                         "load": os.getloadavg()[0]}
        if "grouped" not in done[key]:
            g_lab, g_rep = stream(z, forced, group=a.group * a.tau)
            done[key]["grouped"] = stats(ref, g_lab) | g_rep
        if done[key].get("nightly", {}).get("blob_min_states") != forced.blob_min_states:
            f_lab, _ = stream(z, forced)
            i_lab, i_rep = stream(z, forced, a.nights, nightly_linkage=True)
            done[key]["nightly"] = stats(ref, i_lab) | i_rep | {"blob_min_states": forced.blob_min_states}
            done[key]["nightly_vs_once"] = stats(f_lab, i_lab)
        a.json.write_text(json.dumps(done, indent=1))
        print(json.dumps(done[key]), flush=True)

    rows = [done[f"{n}-{a.seed}"] for n in a.sizes]
    lines = [
        "# Streaming clustering against exact UPGMA",
        "",
        f"Command: `python benchmarks/bench_streaming_quality.py --sizes {' '.join(map(str, a.sizes))}`; machine: {machine()}; "
        f"commit {commit()}; {dt.date.today().isoformat()}; load average {min(r['load'] for r in rows):.1f}–"
        f"{max(r['load'] for r in rows):.1f}. τ = {a.tau:g}; {a.nights} nights; 1 mm band over {a.noise_seeds} draws; "
        f"incremental linkage with blob_min_states = {forced.blob_min_states}.",
        "",
        "| states | exact path (s) | exact vs exact+1 mm: ARI (min) / singletons (min) | job: ARI / singletons (resolution) "
        f"| 0.1 τ, at once: ARI / singletons (micro-clusters) | 0.1 τ grouped at {a.group:g} τ: ARI / singletons "
        "| 0.1 τ, nights, one linkage at the end: ARI / singletons | the same vs at once "
        "| 0.1 τ, nights, incremental linkage every night (the job): ARI / singletons | the same vs at once |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        b_ari = min(x["ari"] for x in r["band"])
        b_sg = min(x["singleton_agree"] for x in r["band"])
        j = r["job"]
        res = "exact" if j["exact"] else f"{j['radius'] / a.tau:.2g} τ"
        lines.append(
            f"| {r['n']:,} | {r['exact_path']} ({r['exact_s']:.0f}) | {statistics.median(x['ari'] for x in r['band']):.4f} "
            f"({b_ari:.4f}) / {statistics.median(x['singleton_agree'] for x in r['band']):.4f} ({b_sg:.4f}) "
            f"| {j['ari']:.4f} / {j['singleton_agree']:.4f} ({res}) "
            f"| {r['forced']['ari']:.4f} / {r['forced']['singleton_agree']:.4f} ({r['forced']['micro_clusters']:,}) "
            f"| {r['grouped']['ari']:.4f} / {r['grouped']['singleton_agree']:.4f} "
            f"| {r['nights']['ari']:.4f} / {r['nights']['singleton_agree']:.4f} "
            f"| {r['nights_vs_once']['ari']:.4f} / {r['nights_vs_once']['singleton_agree']:.4f} "
            f"| {r['nightly']['ari']:.4f} / {r['nightly']['singleton_agree']:.4f} "
            f"| {r['nightly_vs_once']['ari']:.4f} / {r['nightly_vs_once']['singleton_agree']:.4f} |")
    emit(lines, a.out)


if __name__ == "__main__":
    main()
