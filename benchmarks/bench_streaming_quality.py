"""Benchmark: how close is the streaming clustering to exact UPGMA, and does the order of nights matter?

    python benchmarks/bench_streaming_quality.py --sizes 10000 30000 100000 300000 --out docs/benchmarks/streaming_quality.md

For each simulated lake (the first n states of a generated fleet-day, bench_cluster_stability's
``synth_states``), the reference is exact UPGMA cut at τ of the states as generated — the matrix
reference (fastcluster) up to ``--matrix-max`` states, above it the engine's exact paths (sparse
exact, or exact by levels; ``cluster()`` with its default budgets, every state's ``exact`` flag
checked). Then, on each of ``--noise-seeds`` copies of the lake with every coordinate moved by
N(0, (1 mm)²), every variant below is compared with that reference:

- **exact, 1 mm**: exact UPGMA of the moved copy — exact's own band of agreement with itself;
- **job**: what ``curation cluster`` computes with the default ``StreamConfig`` (exact summary while
  it fits, else micro-clusters of radius 0.1 τ), the lake in one night;
- **0.1 τ, at once**: the summary forced to its approximate resolution (what every lake past the
  exact budget runs at, at any size: the summary never coarsens further), in one night;
- **grouped**: the 0.1 τ summary grouped at ``--group`` τ for the linkage, as the nightly job's
  runs do once the summary's pairs exceed ``max_pairs`` (the runs record their grouping radius);
- **nights**: the same states arriving in ``--nights`` nights (consecutive slices), absorbed night by
  night and linked once at the end;
- **nightly**: as the job runs them — the clusters formed every night, from night 2 on by the
  incremental linkage (the previous clusters as blobs plus the night's new micro-clusters);
- **the same, no cluster re-opened**: nightly with ``reopen_share = 0`` (a cluster of ``blob_min_states``
  or more never splits), to show what re-opening the clusters a night grew by a large share buys;
- **nightly vs at once** (order): the nightly labels against the 0.1 τ at-once labels of the same copy.

Every variant is so measured on the same copies as the band, and each cell gives the median over
the draws with the range: one draw is not enough, since a single flipped merge of two large
clusters moves the ARI by a few hundredths, with exact UPGMA itself under 1 mm of noise. A variant
is *inside the band* when its median ARI is at least the band's lowest draw.

ARI = adjusted Rand index against exact; "singletons" = share of states whose singleton flag agrees.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks._machine import commit, emit, machine
from benchmarks.bench_cluster_agreement import reference, stats
from benchmarks.bench_cluster_stability import synth_states
from curation.cluster import StreamConfig
from curation.cluster.engine import ClusterConfig, cluster
from curation.cluster.summary import Summary, absorb_within_budget, cluster_summary, cluster_summary_incremental


def exact(z: np.ndarray, tau: float, matrix_max: int, levels_above: int) -> tuple[np.ndarray, str, float]:
    """Exact UPGMA labels: the matrix reference up to matrix_max states; the engine's exact paths
    with their default budgets up to levels_above; above it exact by levels forced on (no pair
    budget: about 34 min and 3.6 GB at 1M states on this machine, cluster_levels_forced.md)."""
    t0 = time.perf_counter()
    if len(z) <= matrix_max:
        lab, _, _ = reference(z, tau)
        return lab, "matrix", time.perf_counter() - t0
    forced = {"levels_max_pairs": 1e12} if len(z) > levels_above else {}
    r = cluster(z, tau, ClusterConfig(tau=tau, **forced))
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
    incremental = reopened = 0
    for part in np.array_split(np.arange(len(z)), nights):
        m_before = s.m
        s, mic, _, remap = absorb_within_budget(s, z[part], np.zeros(len(part), np.int32), ids[part], cfg)
        fresh = np.bincount(mic, minlength=s.m)       # tonight's states per micro-cluster
        if remap is not None:
            micro = [remap[m] for m in micro]
        micro.append(mic)
        if not nightly_linkage:
            continue
        if cfg.linkage == "incremental" and remap is None and s.radius > 0 and m_before > 0:
            prev = np.full(s.m, -1, np.int64)
            prev[:m_before] = lab
            lab, rep = cluster_summary_incremental(s, prev, cfg.tau, max_pairs=cfg.max_pairs,
                                                   blob_min_states=cfg.blob_min_states,
                                                   reopen_share=cfg.reopen_share, fresh=fresh)
            incremental += 1
            reopened += rep.reopened
        else:
            lab, rep = cluster_summary(s, cfg.tau, max_pairs=cfg.max_pairs)
    if not nightly_linkage:
        lab, rep = cluster_summary(s, cfg.tau, max_pairs=cfg.max_pairs, group_radius=group)
    out = lab[np.concatenate(micro)]
    return out, {"micro_clusters": s.m, "radius": s.radius, "exact": rep.exact, "macro_radius": rep.macro_radius,
                 "pairs": rep.pairs, "incremental_nights": incremental, "reopened": reopened,
                 "seconds": time.perf_counter() - t0}


VARIANTS = ("band", "job", "forced", "grouped", "nights", "nightly", "nightly_no_reopen", "nightly_vs_once",
            "nights_vs_once")


def _moved(z: np.ndarray, seed: int, a: argparse.Namespace) -> np.ndarray:
    """The lake with every coordinate moved by N(0, noise_m²) (noise seed ``seed``)."""
    return z + np.random.default_rng(seed).normal(0.0, a.noise_m, z.shape)


def _draw(zn: np.ndarray, ref: np.ndarray, a: argparse.Namespace, job: StreamConfig, forced: StreamConfig) -> dict:
    """The streaming variants (``a.variants``, default all) on the moved lake ``zn``, against the
    reference (the band, exact UPGMA of the same copy, is measured after: :func:`_band`)."""
    runs = {"job": lambda: stream(zn, job), "forced": lambda: stream(zn, forced),
            "grouped": lambda: stream(zn, forced, group=a.group * a.tau),
            "nights": lambda: stream(zn, forced, a.nights),
            "nightly": lambda: stream(zn, forced, a.nights, nightly_linkage=True),
            "nightly_no_reopen": lambda: stream(zn, replace(forced, reopen_share=0.0), a.nights, nightly_linkage=True)}
    want = set(a.variants or runs)
    want |= {"forced", "nightly"} if "nightly_vs_once" in want else set()
    want |= {"forced", "nights"} if "nights_vs_once" in want else set()
    labs, out = {}, {}
    for name, run in runs.items():
        if name in want:
            labs[name], rep = run()
            out[name] = stats(ref, labs[name]) | rep
    for name, (x, y) in {"nightly_vs_once": ("forced", "nightly"), "nights_vs_once": ("forced", "nights")}.items():
        if x in labs and y in labs and (not a.variants or name in a.variants):
            out[name] = stats(labs[x], labs[y])
    return out | {"load": os.getloadavg()[0]}


def _band(zn: np.ndarray, ref: np.ndarray, a: argparse.Namespace) -> dict:
    """Exact UPGMA of the moved lake against the reference: one draw of exact's own band."""
    lab, _, seconds = exact(zn, a.tau, a.matrix_max, a.levels_above)
    return stats(ref, lab) | {"seconds": seconds}


def _cell(draws: list[dict], variant: str, band_min: float | None = None) -> str:
    """'median (min–max) / lowest singleton agreement', marked when the median is below band_min."""
    draws = [d for d in draws if variant in d]
    if not draws:
        return "not run"
    ari = [d[variant]["ari"] for d in draws]
    sg = min(d[variant]["singleton_agree"] for d in draws)
    med = statistics.median(ari)
    mark = " ✗" if band_min is not None and med < band_min else ""
    return f"{med:.4f} ({min(ari):.4f}–{max(ari):.4f}){mark} / {sg:.4f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 30_000, 100_000, 300_000])
    ap.add_argument("--seed", type=int, default=31)
    ap.add_argument("--noise-seeds", type=int, default=8, help="1 mm draws per lake (every variant runs on each)")
    ap.add_argument("--noise-m", type=float, default=1e-3)
    ap.add_argument("--nights", type=int, default=5)
    ap.add_argument("--matrix-max", type=int, default=40_000)
    ap.add_argument("--levels-above", type=int, default=500_000,
                    help="above this many states the reference is exact UPGMA by levels forced on (no pair budget)")
    ap.add_argument("--skip-band", action="store_true",
                    help="measure the streaming variants only (exact of each moved copy, the band, later)")
    ap.add_argument("--variants", nargs="+", choices=[v for v in VARIANTS if v != "band"], default=None,
                    help="measure only these streaming variants (default: all; the others read 'not run')")
    ap.add_argument("--tau", type=float, default=10.0)
    ap.add_argument("--group", type=float, default=0.3, help="grouping radius of the 'grouped' variant, in tau")
    ap.add_argument("--json", type=Path, default=Path(".bench/streaming_quality.json"),
                    help="results so far (a rerun measures only the draws missing from it)")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    a.json.parent.mkdir(parents=True, exist_ok=True)
    done = json.loads(a.json.read_text()) if a.json.exists() else {}
    job = StreamConfig(tau=a.tau)
    forced = StreamConfig(tau=a.tau, exact_max_states=0, exact_max_pairs=0)
    for n in a.sizes:
        key = f"{n}-{a.seed}"
        z = synth_states(n, a.seed)
        ref_file = a.json.with_name(f"{a.json.stem}-ref-{key}.npy")
        row = done.setdefault(key, {"n": n, "seed": a.seed, "draws": {}})
        if "draws" not in row:             # results of an earlier layout: measure again
            row = done[key] = {"n": n, "seed": a.seed, "draws": {}}
        if ref_file.exists() and "exact_path" in row:
            ref = np.load(ref_file)
        else:
            ref, row["exact_path"], row["exact_s"] = exact(z, a.tau, a.matrix_max, a.levels_above)
            np.save(ref_file, ref)
            a.json.write_text(json.dumps(done, indent=1))
        for k in range(a.noise_seeds):
            seed = str(1000 + k)
            d = row["draws"].get(seed)
            wanted = [v for v in (a.variants or VARIANTS) if v != "band"]
            if d is not None and ("band" in d or a.skip_band) and all(v in d for v in wanted):
                continue
            zn = _moved(z, 1000 + k, a)
            if d is None or not all(v in d for v in wanted):   # the streaming variants first, kept:
                d = row["draws"][seed] = (d or {}) | _draw(zn, ref, a, job, forced)   # the band is the long run
                a.json.write_text(json.dumps(done, indent=1))
            if not a.skip_band and "band" not in d:
                d["band"] = _band(zn, ref, a)
                a.json.write_text(json.dumps(done, indent=1))
            print(n, seed, json.dumps({v: round(d[v]["ari"], 4) for v in VARIANTS if v in d}), flush=True)
    emit(_render(done, a, forced), a.out)


def _render(done: dict, a: argparse.Namespace, forced: StreamConfig) -> list[str]:
    rows = [done[f"{n}-{a.seed}"] for n in a.sizes]
    loads = [d["load"] for r in rows for d in r["draws"].values()]
    lines = [
        "# Streaming clustering against exact UPGMA",
        "",
        f"Command: `python benchmarks/bench_streaming_quality.py --sizes {' '.join(map(str, a.sizes))}"
        f" --noise-seeds {a.noise_seeds}`; machine: {machine()}; commit {commit()}; {dt.date.today().isoformat()}; "
        f"load average {min(loads):.1f}–{max(loads):.1f}. τ = {a.tau:g}; {a.nights} nights; "
        f"incremental linkage with blob_min_states = {forced.blob_min_states}, reopen_share = {forced.reopen_share}.",
        "",
        f"Every cell: ARI against exact UPGMA of the lake as generated, median over {a.noise_seeds} copies moved by "
        "1 mm (lowest–highest), then the lowest share of states whose singleton flag agrees. ✗: the median is below "
        "the band's lowest draw (outside exact's own 1-mm band).",
        "",
        "| states | exact path (s) | exact+1 mm: the band | job (resolution) | 0.1 τ, at once (micro-clusters) "
        f"| 0.1 τ grouped at {a.group:g} τ | 0.1 τ, nights, one linkage at the end "
        "| 0.1 τ, nightly incremental linkage (the job) | the same, no cluster re-opened "
        "| order: nightly vs at once |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        draws = [r["draws"][str(1000 + k)] for k in range(a.noise_seeds) if str(1000 + k) in r["draws"]]
        bands = [d["band"]["ari"] for d in draws if "band" in d]
        lo = min(bands) if bands else None
        j = draws[0].get("job")
        res = "not run" if j is None else "exact" if j["exact"] else f"{j['radius'] / a.tau:.2g} τ"
        forced_draws = [d["forced"]["micro_clusters"] for d in draws if "forced" in d]
        mic = f"{statistics.median(forced_draws):,.0f}" if forced_draws else "not run"
        lines.append(
            f"| {r['n']:,} | {r['exact_path']} ({_seconds(r.get('exact_s'))}) | {_cell(draws, 'band')} "
            f"| {_cell(draws, 'job', lo)} ({res}) | {_cell(draws, 'forced', lo)} ({mic}) "
            f"| {_cell(draws, 'grouped', lo)} | {_cell(draws, 'nights', lo)} | {_cell(draws, 'nightly', lo)} "
            f"| {_cell(draws, 'nightly_no_reopen', lo)} | {_cell(draws, 'nightly_vs_once', lo)} |")
    return lines


def _seconds(s: float | None) -> str:
    return "time not recorded" if s is None else f"{s:.0f}"


if __name__ == "__main__":
    main()
