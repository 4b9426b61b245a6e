"""Tables and figures of the experiment: the paper-style table (per pool size: random, best active,
its α and β, the difference ± standard error over seeds), every fixed α next to the two schedules,
the improvement-over-random figure (one panel per pool size, one line per α, x = β), the learning
curves with the α the validation schedule chose, and the checks against the experiment's target."""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from curation.experiment.common import (
    ACTIVE,
    RANDOM,
    SCHEDULE_SHARE,
    SCHEDULE_VAL,
    SCHEDULES,
    STRATA,
    STRATUM_METRIC,
    ci95,
    se,
    write_csv,
)

Key = tuple[str, float | None, float | None]
PerSeed = dict[int, float]


def _by_config(rows: list[dict[str, Any]], metric: str) -> dict[float, dict[Key, PerSeed]]:
    """pool_share → (policy, α, β) → seed → metric value (α only for the fixed-α policy)."""
    out: dict[float, dict[Key, PerSeed]] = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        key = (r["policy"], r["alpha"] if r["policy"] == ACTIVE else None, r["beta"])
        out[r["pool_share"]][key][r["seed"]] = float(r[metric])
    return out


def _mean(d: PerSeed) -> float:
    return float(np.mean(list(d.values()))) if d else float("nan")


def _diff(a: PerSeed, b: PerSeed) -> tuple[float, float]:
    """Mean and standard error of the paired per-seed difference a − b."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        return float("nan"), float("nan")
    d = [a[s] - b[s] for s in seeds]
    return float(np.mean(d)), se(d)


def _diff_ci(a: PerSeed, b: PerSeed) -> tuple[float, float, float, int]:
    """Mean of the paired per-seed difference a − b, its 95 % interval (:func:`ci95`) and the
    number of seeds paired."""
    seeds = sorted(set(a) & set(b))
    d = [a[s] - b[s] for s in seeds]
    if not d:
        return float("nan"), float("nan"), float("nan"), 0
    return (float(np.mean(d)), *ci95(d), len(d))


def _argmin(configs: dict[Key, PerSeed], keys: Sequence[Key]) -> Key:
    """The key with the lowest mean (ties: lower α, then lower β)."""
    return min(keys, key=lambda k: (_mean(configs[k]), k[1] if k[1] is not None else -1.0, k[2] or 0.0))


def _held_out_best(active: dict[Key, PerSeed], rnd: PerSeed) -> tuple[float, float]:
    """Leave-one-seed-out "best active": for each seed, the (α, β) with the lowest mean over the
    *other* seeds, scored on this seed; mean ± SE of its paired difference to random. Free of the
    winner's curse of the in-sample best (a minimum over 30 noisy means)."""
    seeds = sorted(set(rnd).intersection(*[set(v) for v in active.values()])) if active else []
    if len(seeds) < 2:
        return float("nan"), float("nan")
    d = []
    for s in seeds:
        k = min(active, key=lambda k: (np.mean([active[k][t] for t in seeds if t != s]), k[1], k[2]))
        d.append(active[k][s] - rnd[s])
    return float(np.mean(d)), se(d)


def summarise(rows: list[dict[str, Any]], metric: str = "minADE_5") -> list[dict[str, Any]]:
    """One dict per pool size: random, best active (α, β), the best β per fixed α, the schedules,
    and paired differences (mean, SE) to random and to the best fixed α."""
    table = []
    for share, configs in sorted(_by_config(rows, metric).items()):
        rnd = configs.get((RANDOM, None, None), {})
        active = {k: v for k, v in configs.items() if k[0] == ACTIVE}
        rec: dict[str, Any] = {"pool_share": share,
                               "pool_size": next(r["pool_size"] for r in rows if r["pool_share"] == share),
                               "random": _mean(rnd), "random_se": se(list(rnd.values())) if rnd else float("nan")}
        best: Key | None = None
        if active:
            best = _argmin(active, list(active))
            rec.update(best_alpha=best[1], best_beta=best[2], best=_mean(active[best]),
                       best_se=se(list(active[best].values())))
            rec["best_diff"], rec["best_diff_se"] = _diff(active[best], rnd)
            rec["heldout_diff"], rec["heldout_diff_se"] = _held_out_best(active, rnd)
            per_alpha = {}
            for a in sorted({k[1] for k in active}):
                kb = _argmin(active, [k for k in active if k[1] == a])
                per_alpha[a] = {"beta": kb[2], "mean": _mean(active[kb]), "se": se(list(active[kb].values())),
                                "diff": _diff(active[kb], rnd)}
            rec["per_alpha"] = per_alpha
        scheds = {}
        for name in SCHEDULES:
            sk = next((k for k in configs if k[0] == name), None)
            if sk is None:
                continue
            v = configs[sk]
            alphas = {r["seed"]: r["alpha"] for r in rows if r["policy"] == name and r["pool_share"] == share}
            s: dict[str, Any] = {"beta": sk[2], "mean": _mean(v), "se": se(list(v.values())),
                                 "diff": _diff(v, rnd), "alphas": [alphas[k] for k in sorted(alphas)]}
            if best is not None:
                s["vs_best"] = _diff(v, active[best])
                same_beta = [k for k in active if k[2] == sk[2]]
                if same_beta:
                    kb = _argmin(active, same_beta)
                    s["best_same_beta_alpha"] = kb[1]
                    s["vs_best_same_beta"] = _diff(v, active[kb])
            scheds[name] = s
        rec["schedules"] = scheds
        table.append(rec)
    return table


def _pm(m: float, s: float, sign: bool = False) -> str:
    if not np.isfinite(m):
        return "–"
    return f"{m:+.3f} ± {s:.3f}" if sign else f"{m:.3f} ± {s:.3f}"


def paper_table(rows: list[dict[str, Any]], metrics: Sequence[str] = ("minADE_5", "minADE_10")) -> str:
    """The paper's Table: per pool size and metric, random, best active (Δ) and its (α, β)."""
    summ = {m: summarise(rows, m) for m in metrics}
    head = ("| pool | states | " + " | ".join(f"{m} random | {m} best active (Δ ± SE) | α, β" for m in metrics)
            + " |")
    lines = [head, "|---|---|" + "---|---|---|" * len(metrics)]
    for i, s0 in enumerate(summ[metrics[0]]):
        cells = []
        for m in metrics:
            s = summ[m][i]
            nan = float("nan")
            delta = _pm(s.get("best_diff", nan), s.get("best_diff_se", nan), True)
            cells += [_pm(s["random"], s["random_se"]), f"{s.get('best', nan):.3f} ({delta})",
                      f"({s.get('best_alpha', float('nan')):.1f}, {s.get('best_beta', float('nan')):.1f})"]
        lines.append(f"| {s0['pool_share']:.0%} | {s0['pool_size']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown(rows: list[dict[str, Any]], metrics: Sequence[str] = ("minADE_5", "minADE_10")) -> str:
    seeds = sorted({r["seed"] for r in rows})
    lines = [f"Means over {len(seeds)} seed(s) ({', '.join(map(str, seeds))}); ± = standard error over seeds; "
             "Δ = paired per-seed difference to random (negative = better than random).", "",
             "#### The paper's table", "", paper_table(rows, metrics), ""]
    for metric in metrics:
        summ = summarise(rows, metric)
        names = [n for n in SCHEDULES if any(n in s["schedules"] for s in summ)]
        lines += [f"#### {metric}", "",
                  "| pool | states | random | best active | α | β | Δ best − random | Δ held-out best − random | "
                  + " | ".join(f"{n} (α chosen) | Δ {n} − random" for n in names) + " |",
                  "|---|---|---|---|---|---|---|---|" + "---|---|" * len(names)]
        for s in summ:
            cells = []
            for n in names:
                sc = s["schedules"].get(n)
                if sc is None:
                    cells += ["–", "–"]
                    continue
                al = sc["alphas"]
                chosen = f"{al[0]:.1f}" if len(set(al)) == 1 else "/".join(f"{a:.1f}" for a in al)
                cells += [f"{_pm(sc['mean'], sc['se'])} ({chosen})", _pm(*sc["diff"], True)]
            lines.append(f"| {s['pool_share']:.0%} | {s['pool_size']} | {_pm(s['random'], s['random_se'])} | "
                         f"{_pm(s.get('best', float('nan')), s.get('best_se', float('nan')))} | "
                         f"{s.get('best_alpha', float('nan')):.1f} | {s.get('best_beta', float('nan')):.1f} | "
                         f"{_pm(s.get('best_diff', float('nan')), s.get('best_diff_se', float('nan')), True)} | "
                         f"{_pm(s.get('heldout_diff', float('nan')), s.get('heldout_diff_se', float('nan')), True)} | "
                         + " | ".join(cells) + " |")
        lines.append("")
        alphas = sorted({a for s in summ for a in s.get("per_alpha", {})})
        if alphas:
            lines += [f"{metric} per fixed α (its best β in brackets; Δ to random ± SE) next to the schedules:", "",
                      "| pool | " + " | ".join(f"α={a:.1f}" for a in alphas) + "".join(f" | {n}" for n in names) + " |",
                      "|---|" + "---|" * (len(alphas) + len(names))]
            for s in summ:
                cells = []
                for a in alphas:
                    p = s["per_alpha"].get(a)
                    cells.append(f"{p['mean']:.3f} [β {p['beta']:.1f}] ({_pm(*p['diff'], True)})" if p else "–")
                for n in names:
                    sc = s["schedules"].get(n)
                    cells.append(f"{sc['mean']:.3f} [β {sc['beta']:.1f}] ({_pm(*sc['diff'], True)})" if sc else "–")
                lines.append(f"| {s['pool_share']:.0%} | " + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines)


BALANCED = f"{STRATUM_METRIC}_balanced"


def has_strata(rows: list[dict[str, Any]]) -> bool:
    """Whether the rows carry the per-stratum scores (runs written before they existed do not)."""
    return bool(rows) and all(r.get(BALANCED) is not None for r in rows)


def summary_table(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The summary table: per pool size and policy (random, the best fixed (α, β) by the plain mean,
    each schedule), the plain mean of minADE_5, its per-stratum means and the balanced mean side by
    side, and for the plain and the balanced mean the paired difference to random over seeds with
    its 95 % interval (``diff``, ``lo``, ``hi``, ``seeds``; lo = hi = NaN below two seeds)."""
    metrics = [STRATUM_METRIC] + ([f"{STRATUM_METRIC}_{n}" for n, _, _ in STRATA] + [BALANCED]
                                  if has_strata(rows) else [])
    by = {m: _by_config(rows, m) for m in metrics}
    out = []
    for s in summarise(rows, STRATUM_METRIC):
        share = s["pool_share"]
        keys: list[tuple[str, Key]] = [(RANDOM, (RANDOM, None, None))]
        if "best" in s:
            keys.append((f"best fixed (α={s['best_alpha']:g}, β={s['best_beta']:g})",
                         (ACTIVE, s["best_alpha"], s["best_beta"])))
        for name in SCHEDULES:
            sk = next((k for k in by[STRATUM_METRIC][share] if k[0] == name), None)
            if sk is not None:
                keys.append((name, sk))
        for label, key in keys:
            if key not in by[STRATUM_METRIC][share]:
                continue
            rec: dict[str, Any] = {"pool_share": share, "pool_size": s["pool_size"], "policy": label,
                                   "means": {m: _mean(by[m][share].get(key, {})) for m in metrics}, "vs_random": {}}
            if key[0] != RANDOM:
                for m in (STRATUM_METRIC, BALANCED):
                    if m in by:
                        d, lo, hi, n = _diff_ci(by[m][share][key], by[m][share].get((RANDOM, None, None), {}))
                        rec["vs_random"][m] = {"diff": d, "lo": lo, "hi": hi, "seeds": n}
            out.append(rec)
    return out


def summary_markdown(rows: list[dict[str, Any]]) -> str:
    """:func:`summary_table` as markdown: one line per pool size and policy."""
    table = summary_table(rows)
    strata = has_strata(rows)
    cols = ["plain"] + ([n for n, _, _ in STRATA] + ["balanced"] if strata else [])
    diffs = ["Δ plain − random [95 % CI]"] + (["Δ balanced − random [95 % CI]"] if strata else [])
    seeds = sorted({r["seed"] for r in rows})

    def ci(x: dict[str, Any] | None) -> str:
        if not x or not np.isfinite(x["diff"]):
            return "–"
        if not np.isfinite(x["lo"]):
            return f"{x['diff']:+.3f} [one seed]"
        return f"{x['diff']:+.3f} [{x['lo']:+.3f}, {x['hi']:+.3f}]"

    lines = [f"{STRATUM_METRIC} over {len(seeds)} seed(s): the plain mean over the test split"
             + (", its per-stratum means (by the training states in the test state's cluster) and the balanced "
                "mean (the strata with equal weight)" if strata else "")
             + "; Δ = paired per-seed difference to random with its two-sided 95 % Student-t interval "
             "(negative = better than random). The best fixed (α, β) is chosen on these seeds (in-sample).", "",
             "| pool | policy | " + " | ".join(cols + diffs) + " |", "|---|---|" + "---|" * (len(cols) + len(diffs))]
    keys = [STRATUM_METRIC] + ([f"{STRATUM_METRIC}_{n}" for n, _, _ in STRATA] + [BALANCED] if strata else [])
    for r in table:
        vals = [f"{r['means'][k]:.3f}" if np.isfinite(r["means"][k]) else "–" for k in keys]
        ds = [ci(r["vs_random"].get(STRATUM_METRIC))] + ([ci(r["vs_random"].get(BALANCED))] if strata else [])
        lines.append(f"| {r['pool_share']:.0%} | {r['policy']} | " + " | ".join(vals + ds) + " |")
    return "\n".join(lines) + "\n"


def against_target(rows: list[dict[str, Any]], metric: str = "minADE_5") -> dict[str, Any]:
    """The experiment's target, checked on ``metric``: (1) best active ≤ random in mean at every pool
    size, (2) beyond one SE (Δ + SE < 0) at ≥ 3 of 5, (3) best α non-decreasing in the pool size and
    higher at the largest than at the smallest, (4) the validation schedule matches (Δ to the best
    fixed α ≤ its SE) or beats (Δ < 0) the best fixed α at ≥ 3 of 5. Also: the held-out best active,
    the pool-share schedule, and the learning curve of random (10 % → 50 %)."""
    summ = [s for s in summarise(rows, metric) if "best" in s]
    n = len(summ)
    le = [s["pool_share"] for s in summ if s["best_diff"] <= 0]
    beyond = [s["pool_share"] for s in summ if s["best_diff"] + s["best_diff_se"] < 0]
    ho_le = [s["pool_share"] for s in summ if s["heldout_diff"] <= 0]
    ho_beyond = [s["pool_share"] for s in summ if s["heldout_diff"] + s["heldout_diff_se"] < 0]
    best_alpha = [s["best_alpha"] for s in summ]
    rising = bool(n >= 2 and all(b >= a for a, b in zip(best_alpha, best_alpha[1:], strict=False))
                  and best_alpha[-1] > best_alpha[0])
    out: dict[str, Any] = {
        "metric": metric, "pool_sizes": n,
        "active_le_random": le, "active_beyond_1se": beyond,
        "heldout_le_random": ho_le, "heldout_beyond_1se": ho_beyond,
        "best_alpha": best_alpha, "best_alpha_rising": rising,
        "met_every_size": len(le) == n, "met_beyond_1se": len(beyond) >= 3, "met_rising": rising,
    }
    for name in SCHEDULES:
        ss = [s for s in summ if name in s["schedules"]]
        if not ss:
            continue
        vs = [(s["pool_share"], *s["schedules"][name]["vs_best"]) for s in ss]
        beats = [p for p, d, e in vs if d < 0]
        matches = [p for p, d, e in vs if d <= e]
        out[name] = {"vs_best": vs, "beats": beats, "matches_or_beats": matches,
                     "vs_random": [(s["pool_share"], *s["schedules"][name]["diff"]) for s in ss],
                     "alphas": [s["schedules"][name]["alphas"] for s in ss], "met": len(matches) >= 3}
    lo, hi = (min(s["pool_share"] for s in summ), max(s["pool_share"] for s in summ)) if summ else (None, None)
    rnd_lo = {r["seed"]: r[metric] for r in rows if r["policy"] == RANDOM and r["pool_share"] == lo}
    rnd_hi = {r["seed"]: r[metric] for r in rows if r["policy"] == RANDOM and r["pool_share"] == hi}
    out["random_curve"] = _diff(rnd_hi, rnd_lo)
    out["val_test_spearman"] = _val_test_agreement(rows, metric)
    out["novel_minus_typical"] = _novel_minus_typical(rows, metric)
    return out


def _novel_minus_typical(rows: list[dict[str, Any]], metric: str) -> list[tuple[float, float, float]]:
    """Per pool size: the paired difference (mean, SE) between the largest and the smallest α of the
    sweep (all novel vs all typical), each at its best β — the paper's two lines that swap places."""
    out = []
    for share, configs in sorted(_by_config(rows, metric).items()):
        active = [k for k in configs if k[0] == ACTIVE]
        if not active:
            continue
        lo, hi = min(k[1] for k in active), max(k[1] for k in active)  # type: ignore[type-var]
        if lo == hi:
            continue
        k_lo = _argmin(configs, [k for k in active if k[1] == lo])
        k_hi = _argmin(configs, [k for k in active if k[1] == hi])
        out.append((share, *_diff(configs[k_hi], configs[k_lo])))
    return out


def _val_test_agreement(rows: list[dict[str, Any]], metric: str) -> list[tuple[float, float]]:
    """Per pool size: Spearman rank correlation, over the fixed (α, β) configurations, between the
    mean validation minADE_5 and the mean test ``metric`` — how well the validation split ranks what
    the test split ranks (the validation schedule relies on it)."""
    from scipy.stats import spearmanr

    val = _by_config([r for r in rows if "val_minADE_5" in r and r["val_minADE_5"] == r["val_minADE_5"]],
                     "val_minADE_5")
    test = _by_config(rows, metric)
    out = []
    for share in sorted(val):
        keys = sorted(k for k in val[share] if k[0] == ACTIVE and k in test[share])
        if len(keys) >= 3:
            rho = spearmanr([_mean(val[share][k]) for k in keys], [_mean(test[share][k]) for k in keys])[0]
            out.append((share, float(rho)))
    return out


def target_markdown(t: dict[str, Any]) -> str:
    """The "Against the target" section, from :func:`against_target`."""
    def sizes(x: list[float]) -> str:
        return ", ".join(f"{p:.0%}" for p in x) or "none"

    def yes(b: bool) -> str:
        return "**met**" if b else "**not met**"

    n = t["pool_sizes"]
    lines = [f"Computed on {t['metric']} by `curation.experiment.report.against_target`.", "",
             f"- best active ≤ random in mean at every pool size: {len(t['active_le_random'])} of {n} "
             f"({sizes(t['active_le_random'])}) — {yes(t['met_every_size'])}",
             f"- beyond one standard error (Δ + SE < 0) at ≥ 3 of 5: {len(t['active_beyond_1se'])} of {n} "
             f"({sizes(t['active_beyond_1se'])}) — {yes(t['met_beyond_1se'])}",
             f"- best α rising with the pool size: {', '.join(f'{a:.1f}' for a in t['best_alpha'])} — "
             f"{yes(t['met_rising'])}",
             f"- without the winner's curse (best (α, β) chosen on the other seeds, scored on the held-out seed): "
             f"≤ random at {len(t['heldout_le_random'])} of {n} ({sizes(t['heldout_le_random'])}), beyond one SE "
             f"at {len(t['heldout_beyond_1se'])} of {n} ({sizes(t['heldout_beyond_1se'])})"]
    for name in SCHEDULES:
        if name not in t:
            continue
        s = t[name]
        vs = "; ".join(f"{p:.0%} {d:+.3f} ± {e:.3f}" for p, d, e in s["vs_best"])
        vr = "; ".join(f"{p:.0%} {d:+.3f} ± {e:.3f}" for p, d, e in s["vs_random"])
        lines.append(f"- {name} matches (Δ ≤ SE) or beats (Δ < 0) the best fixed (α, β): "
                     f"{len(s['matches_or_beats'])} of {n} ({sizes(s['matches_or_beats'])}; beats in mean at "
                     f"{len(s['beats'])}: {sizes(s['beats'])}) — {yes(s['met'])}. Δ to the best fixed: {vs}. "
                     f"Δ to random: {vr}.")
    d, e = t["random_curve"]
    lines.append(f"- learning curve: random at the largest pool − random at the smallest = {d:+.3f} ± {e:.3f}")
    if t.get("novel_minus_typical"):
        lines.append("- all novel − all typical (largest − smallest α, best β each; < 0 = novel better): "
                     + "; ".join(f"{p:.0%} {d:+.3f} ± {e:.3f}" for p, d, e in t["novel_minus_typical"]))
    if t.get("val_test_spearman"):
        lines.append("- validation ↔ test agreement (Spearman ρ over the fixed (α, β), validation minADE_5 vs test "
                     f"{t['metric']}): " + ", ".join(f"{p:.0%} {r:+.2f}" for p, r in t["val_test_spearman"]))
    return "\n".join(lines)


def strata_markdown(rows: list[dict[str, Any]], info: dict[str, Any] | None = None) -> str:
    """Per pool size, per stratum of test states (by the training states in their cluster): random's
    mean and the paired difference to random of the best fixed (α, β) by the plain metric and of each
    schedule; then the target checked on the stratum-balanced mean."""
    summ = summarise(rows, STRATUM_METRIC)
    names = [n for n in SCHEDULES if any(n in s["schedules"] for s in summ)]
    counts = (info or {}).get("test_strata") or {}
    total = sum(counts.values())
    shares = ", ".join(f"{name} {counts[name] / total:.1%}" for name, _, _ in STRATA if name in counts) if total else ""
    head = ["pool", "stratum", "random"] + ["best fixed (α, β) − random"] + [f"{n} − random" for n in names]
    bounds = ", ".join(f"{name} {lo}" + (f"–{int(hi) - 1}" if np.isfinite(hi) and hi - lo > 1 else
                                         "" if np.isfinite(hi) else "+") for name, lo, hi in STRATA)
    lines = [f"{STRATUM_METRIC} per stratum of test states, by the training states in their cluster ({bounds})"
             + (f"; test split: {shares}" if shares else "") + ". Balanced = the equal-weight mean of the "
             "strata. Δ = paired per-seed difference to random, ± SE.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summ:
        if "best" not in s:
            continue
        best = (ACTIVE, s["best_alpha"], s["best_beta"])
        for name in [n for n, _, _ in STRATA] + ["balanced"]:
            cfg = _by_config(rows, f"{STRATUM_METRIC}_{name}")[s["pool_share"]]
            rnd = cfg.get((RANDOM, None, None), {})
            cells = [f"{s['pool_share']:.0%}", name if name != "balanced" else "**balanced**",
                     f"{_mean(rnd):.3f}", _pm(*_diff(cfg.get(best, {}), rnd), True)
                     + f" ({s['best_alpha']:.1f}, {s['best_beta']:.1f})"]
            for n in names:
                key = next((k for k in cfg if k[0] == n), None)
                cells.append(_pm(*_diff(cfg[key], rnd), True) if key else "–")
            lines.append("| " + " | ".join(cells) + " |")
    t = against_target(rows, BALANCED)
    lines += ["", f"On the balanced mean ({BALANCED}; not the target's metric): best active ≤ random at "
              f"{len(t['active_le_random'])} of {t['pool_sizes']}, beyond one SE at {len(t['active_beyond_1se'])}, "
              f"best α {', '.join(f'{a:.1f}' for a in t['best_alpha'])}."]
    return "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], path: Path, metric: str = "minADE_5") -> None:
    """Improvement over random (random − active, metres; > 0 = better) vs β, one line per α, one panel
    per pool size (the paper's figures); the schedules as dashed horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = _by_config(rows, metric)
    shares = sorted(data)
    fig, axes = plt.subplots(1, len(shares), figsize=(3.2 * len(shares), 3.3), sharey=True, squeeze=False)
    alphas = sorted({r["alpha"] for r in rows if r["policy"] == ACTIVE})
    cmap = plt.get_cmap("plasma")
    colors = {SCHEDULE_SHARE: "grey", SCHEDULE_VAL: "crimson"}
    values: list[float] = []
    for ax, share in zip(axes[0], shares, strict=True):
        configs = data[share]
        rnd = configs.get((RANDOM, None, None), {})
        for i, a in enumerate(alphas):
            ks = sorted((k for k in configs if k[0] == ACTIVE and k[1] == a), key=lambda k: k[2] or 0.0)
            if not ks:
                continue
            d = [_diff(rnd, configs[k]) for k in ks]
            values += [x[0] for x in d]
            ax.errorbar([k[2] for k in ks], [x[0] for x in d], yerr=[x[1] for x in d], marker="o", ms=3,
                        capsize=2, color=cmap(0.85 * i / max(1, len(alphas) - 1)), label=f"α={a:.1f}")
        for name in SCHEDULES:
            sk = next((k for k in configs if k[0] == name), None)
            if sk is not None:
                values.append(_diff(rnd, configs[sk])[0])
                ax.axhline(values[-1], ls="--", color=colors[name], label=name)
        ax.axhline(0.0, color="black", lw=0.8)
        ax.set_title(f"pool {share:.0%}")
        ax.set_xlabel("β")
    ylabel = f"{metric}: random − active (m)"
    finite = [v for v in values if np.isfinite(v)]
    if finite:  # the worst configurations lose by far more than the best gain: clip below
        top = max(max(finite), 0.02)
        low = max(min(finite), -5 * top)
        axes[0][0].set_ylim(low - 0.1 * top, top + 0.25 * top)
        if low > min(finite):
            ylabel += f"\n(clipped at {low:+.2f})"
    axes[0][0].set_ylabel(ylabel)
    axes[0][-1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def curve_figure(rows: list[dict[str, Any]], path: Path, metric: str = "minADE_5") -> None:
    """Left: the learning curves (metric vs pool share) of random, the best fixed (α, β), α = 0 and
    α = 1 (best β each) and the schedules, ± SE. Right: the α the validation schedule chose per round
    (every seed, jittered) against the best fixed α and the pool-share schedule."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summ = summarise(rows, metric)
    x = [s["pool_share"] for s in summ]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax.errorbar(x, [s["random"] for s in summ], yerr=[s["random_se"] for s in summ], color="black", marker="o",
                capsize=2, label="random")
    if all("best" in s for s in summ):
        ax.errorbar(x, [s["best"] for s in summ], yerr=[s["best_se"] for s in summ], color="tab:green", marker="s",
                    capsize=2, label="best fixed (α, β)")
        for a, c in ((0.0, "tab:blue"), (1.0, "tab:orange")):
            if all(a in s["per_alpha"] for s in summ):
                ax.errorbar(x, [s["per_alpha"][a]["mean"] for s in summ], yerr=[s["per_alpha"][a]["se"] for s in summ],
                            color=c, marker=".", capsize=2, ls=":", label=f"α={a:.0f} (best β)")
    colors = {SCHEDULE_SHARE: "grey", SCHEDULE_VAL: "crimson"}
    for name in SCHEDULES:
        if all(name in s["schedules"] for s in summ):
            sc = [s["schedules"][name] for s in summ]
            ax.errorbar(x, [c["mean"] for c in sc], yerr=[c["se"] for c in sc], color=colors[name], marker="^",
                        capsize=2, ls="--", label=name)
    ax.set_xlabel("pool (share of the training split)")
    ax.set_ylabel(f"{metric} (m)")
    ax.legend(fontsize=7)
    ax.set_title("learning curves")
    rng = np.random.default_rng(0)
    if all(SCHEDULE_VAL in s["schedules"] for s in summ):
        for s in summ:
            al = s["schedules"][SCHEDULE_VAL]["alphas"]
            ax2.scatter(s["pool_share"] + rng.uniform(-0.012, 0.012, len(al)), al, color="crimson", alpha=0.6, s=14)
        ax2.plot(x, [np.mean(s["schedules"][SCHEDULE_VAL]["alphas"]) for s in summ], color="crimson",
                 label=f"{SCHEDULE_VAL}: chosen α (dots: seeds; line: mean)")
    if all("best_alpha" in s for s in summ):
        ax2.plot(x, [s["best_alpha"] for s in summ], color="tab:green", marker="s", label="best fixed α (test)")
    if all(SCHEDULE_SHARE in s["schedules"] for s in summ):
        ax2.plot(x, [s["schedules"][SCHEDULE_SHARE]["alphas"][0] for s in summ], color="grey", ls="--",
                 label=SCHEDULE_SHARE)
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_xlabel("pool (share of the training split)")
    ax2.set_ylabel("α")
    ax2.legend(fontsize=7)
    ax2.set_title("α per round")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def read_rows(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a ``runs.csv`` written by :func:`write_outputs`, with their types back."""
    import csv

    ints = {"seed", "round", "pool_size", "test_states", "novel_picks", "familiar_picks", "random_fill_picks"}
    text = {"policy", "val_candidates"}
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows.append({k: (v if k in text else int(v) if k in ints else None if v == "" else float(v))
                         for k, v in r.items()})
    return rows


def rerender(out: str | Path) -> dict[str, str]:
    """Rewrite the tables, summary and figures of a finished run from its ``runs.csv`` and the
    ``info`` of its ``summary.json`` (after a change to this module)."""
    out = Path(out)
    info = json.loads((out / "summary.json").read_text())["info"]
    return write_outputs(read_rows(out / "runs.csv"), out, info)


def write_outputs(rows: list[dict[str, Any]], out: Path, info: dict[str, Any]) -> dict[str, str]:
    """runs.csv, summary.json, table.md (tables + the target checks) and the figures under ``out``;
    returns name → path."""
    files = {"csv": out / "runs.csv", "table": out / "table.md", "summary": out / "summary.json",
             "figure": out / "experiment_minade5.png", "figure_minade10": out / "experiment_minade10.png",
             "figure_curve": out / "experiment_curve.png"}
    write_csv(rows, files["csv"])
    target = against_target(rows, "minADE_5")
    split = (info.get("split") or {}).get("kind", "log-hash")
    text = (f"#### Summary ({split} split, model {info.get('model', 'mlp')})\n\n" + summary_markdown(rows) + "\n"
            + markdown(rows) + "\n#### Against the target\n\n" + target_markdown(target) + "\n")
    summary = {"info": info, "summary_table": summary_table(rows), "minADE_5": summarise(rows, "minADE_5"),
               "minADE_10": summarise(rows, "minADE_10"),
               "target": target, "target_minADE_10": against_target(rows, "minADE_10")}
    if has_strata(rows):
        text += "\n#### By stratum of test states\n\n" + strata_markdown(rows, info)
        summary["target_" + BALANCED] = against_target(rows, BALANCED)
    files["table"].write_text(text)
    files["summary"].write_text(json.dumps(summary, indent=2, default=str) + "\n")
    figure(rows, files["figure"], "minADE_5")
    figure(rows, files["figure_minade10"], "minADE_10")
    curve_figure(rows, files["figure_curve"], "minADE_5")
    return {k: str(v) for k, v in files.items()}
