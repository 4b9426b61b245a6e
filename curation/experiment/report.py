"""Tables and figures of the experiment: the paper-style table (per pool size: random, best active,
its α and β, the difference ± standard error over seeds), the schedule next to every fixed α, and
the improvement-over-random figure (one panel per pool size, one line per α, x = β)."""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from curation.experiment.run import se, write_csv

Key = tuple[str, float | None, float | None]


def _by_config(rows: list[dict[str, Any]], metric: str) -> dict[float, dict[Key, dict[int, float]]]:
    """pool_share → (policy, α, β) → seed → metric value."""
    out: dict[float, dict[Key, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        key = (r["policy"], r["alpha"] if r["policy"] == "active" else None, r["beta"])
        out[r["pool_share"]][key][r["seed"]] = float(r[metric])
    return out


def _diff(a: dict[int, float], b: dict[int, float]) -> tuple[float, float]:
    """Mean and standard error of the paired per-seed difference a − b."""
    seeds = sorted(set(a) & set(b))
    d = [a[s] - b[s] for s in seeds]
    return float(np.mean(d)), se(d)


def summarise(rows: list[dict[str, Any]], metric: str = "minADE_5") -> list[dict[str, Any]]:
    """One dict per pool size: random, best active (α, β), schedule, and paired differences."""
    table = []
    for share, configs in sorted(_by_config(rows, metric).items()):
        rnd = configs.get(("random", None, None), {})
        active = {k: v for k, v in configs.items() if k[0] == "active"}
        sched = next((v for k, v in configs.items() if k[0] == "schedule"), {})
        rec: dict[str, Any] = {"pool_share": share, "pool_size": next(r["pool_size"] for r in rows
                                                                      if r["pool_share"] == share),
                               "random": float(np.mean(list(rnd.values()))) if rnd else float("nan"),
                               "random_se": se(list(rnd.values())) if rnd else float("nan")}
        if active:
            best = min(active, key=lambda k: (np.mean(list(active[k].values())), k[1], k[2]))
            rec.update(best_alpha=best[1], best_beta=best[2], best=float(np.mean(list(active[best].values()))),
                       best_se=se(list(active[best].values())))
            rec["best_diff"], rec["best_diff_se"] = _diff(active[best], rnd)
            per_alpha = {}
            for a in sorted({k[1] for k in active}):
                ks = [k for k in active if k[1] == a]
                kb = min(ks, key=lambda k: (np.mean(list(active[k].values())), k[2]))
                per_alpha[a] = {"beta": kb[2], "mean": float(np.mean(list(active[kb].values()))),
                                "diff": _diff(active[kb], rnd)}
            rec["per_alpha"] = per_alpha
        if sched:
            rec["schedule"] = float(np.mean(list(sched.values())))
            rec["schedule_se"] = se(list(sched.values()))
            rec["schedule_diff"], rec["schedule_diff_se"] = _diff(sched, rnd)
            rec["schedule_alpha"] = next(r["alpha"] for r in rows if r["policy"] == "schedule"
                                         and r["pool_share"] == share)
        table.append(rec)
    return table


def markdown(rows: list[dict[str, Any]], metrics: Sequence[str] = ("minADE_5", "minADE_10")) -> str:
    seeds = sorted({r["seed"] for r in rows})
    lines = [f"Means over {len(seeds)} seed(s) ({', '.join(map(str, seeds))}); ± = standard error over seeds; "
             "Δ = paired per-seed difference to random (negative = better than random).", ""]
    for metric in metrics:
        summ = summarise(rows, metric)
        lines += [f"### {metric}", "",
                  "| pool | states | random | best active | α | β | Δ best − random | schedule (α) | Δ schedule − random |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for s in summ:
            sched = (f"{s['schedule']:.3f} ± {s['schedule_se']:.3f} ({s['schedule_alpha']:.1f})"
                     if "schedule" in s else "–")
            sd = f"{s['schedule_diff']:+.3f} ± {s['schedule_diff_se']:.3f}" if "schedule" in s else "–"
            lines.append(f"| {s['pool_share']:.0%} | {s['pool_size']} | {s['random']:.3f} ± {s['random_se']:.3f} | "
                         f"{s.get('best', float('nan')):.3f} ± {s.get('best_se', float('nan')):.3f} | "
                         f"{s.get('best_alpha', float('nan')):.1f} | {s.get('best_beta', float('nan')):.1f} | "
                         f"{s.get('best_diff', float('nan')):+.3f} ± {s.get('best_diff_se', float('nan')):.3f} | "
                         f"{sched} | {sd} |")
        lines.append("")
        alphas = sorted({a for s in summ for a in s.get("per_alpha", {})})
        if alphas:
            lines += [f"{metric} per fixed α (best β for that α; Δ to random) next to the schedule:", "",
                      "| pool | " + " | ".join(f"α={a:.1f}" for a in alphas) + " | schedule |",
                      "|---|" + "---|" * (len(alphas) + 1)]
            for s in summ:
                cells = []
                for a in alphas:
                    pa_ = s["per_alpha"].get(a)
                    cells.append(f"{pa_['mean']:.3f} ({pa_['diff'][0]:+.3f})" if pa_ else "–")
                sched = f"{s['schedule']:.3f} ({s['schedule_diff']:+.3f})" if "schedule" in s else "–"
                lines.append(f"| {s['pool_share']:.0%} | " + " | ".join(cells) + f" | {sched} |")
            lines.append("")
    return "\n".join(lines)


def figure(rows: list[dict[str, Any]], path: Path, metric: str = "minADE_5") -> None:
    """Improvement over random (random − active, metres; > 0 = better) vs β, one line per α, one panel
    per pool size; the schedule as a dashed horizontal line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = _by_config(rows, metric)
    shares = sorted(data)
    fig, axes = plt.subplots(1, len(shares), figsize=(3.2 * len(shares), 3.2), sharey=True, squeeze=False)
    alphas = sorted({r["alpha"] for r in rows if r["policy"] == "active"})
    cmap = plt.get_cmap("viridis")
    for ax, share in zip(axes[0], shares, strict=True):
        configs = data[share]
        rnd = configs.get(("random", None, None), {})
        for i, a in enumerate(alphas):
            ks = sorted((k for k in configs if k[0] == "active" and k[1] == a), key=lambda k: k[2])
            if not ks:
                continue
            d = [_diff(rnd, configs[k]) for k in ks]
            ax.errorbar([k[2] for k in ks], [x[0] for x in d], yerr=[x[1] for x in d], marker="o", ms=3,
                        capsize=2, color=cmap(i / max(1, len(alphas) - 1)), label=f"α={a:.1f}")
        sched = next((v for k, v in configs.items() if k[0] == "schedule"), None)
        if sched:
            ax.axhline(_diff(rnd, sched)[0], ls="--", color="crimson", label="schedule")
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.set_title(f"pool {share:.0%}")
        ax.set_xlabel("β")
    axes[0][0].set_ylabel(f"{metric}: random − active (m)")
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(rows: list[dict[str, Any]], out: Path, info: dict[str, Any]) -> dict[str, str]:
    """runs.csv, summary.json, table.md and the figures under ``out``; returns name → path."""
    files = {"csv": out / "runs.csv", "table": out / "table.md", "summary": out / "summary.json",
             "figure": out / "experiment_minade5.png", "figure_minade10": out / "experiment_minade10.png"}
    write_csv(rows, files["csv"])
    files["table"].write_text(markdown(rows) + "\n")
    summary = {"info": info, "minADE_5": summarise(rows, "minADE_5"), "minADE_10": summarise(rows, "minADE_10")}
    files["summary"].write_text(json.dumps(summary, indent=2, default=str) + "\n")
    figure(rows, files["figure"], "minADE_5")
    figure(rows, files["figure_minade10"], "minADE_10")
    return {k: str(v) for k, v in files.items()}
