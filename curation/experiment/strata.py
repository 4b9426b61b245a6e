"""Where selection policies differ: the test error split by how familiar each test state's
situation is to the training split (the number of training states in its cluster).

The experiment's headline number is the mean minADE_5 over the whole test split. Selection changes
*which* situations the pool covers; this breakdown shows, per stratum of test states, how much each
policy's error differs from random selection, how many of those states have their cluster in the
pool (coverage), and how much each stratum contributes to the difference in the overall mean
(its share of the test split × its difference). ``benchmarks/bench_experiment_strata.py`` runs it;
docs/benchmarks/experiment.md records the result.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from curation.experiment.common import ACTIVE, RANDOM, STRATA, STRATUM_METRIC, frequency_strata, se
from curation.experiment.context import ExperimentContext, run_jobs
from curation.experiment.run import EXPERIMENT_TRAIN, MODELS, POOL_SHARES, Job, experiment_splits, predict, rounds
from curation.lake import Lake
from curation.retrain.metrics import per_agent
from curation.retrain.training import TrainConfig

__all__ = ["STRATA", "frequency_strata", "run_strata", "strata_markdown", "summarise_strata"]


def strata_job(ctx: ExperimentContext, job: Job) -> list[dict[str, Any]]:
    """All rounds of one policy (:func:`curation.experiment.run.rounds`): per stratum of the test
    split, its size, the mean test minADE_5 and the share of its states whose cluster is in the pool."""
    train, test, strata = ctx.train, ctx.test, ctx.strata
    assert strata is not None
    rows = []
    for r in rounds(ctx, job):
        pred, prob = predict(r["model"], test)
        err = per_agent(pred, prob, test.fut)[STRATUM_METRIC]
        covered = np.isin(test.cluster_id, np.unique(train.cluster_id[r["labeled"]]))
        for i, (name, _, _) in enumerate(STRATA):
            sel = strata == i
            rows.append({"policy": job.policy, "alpha": r["alpha"], "beta": job.beta, "seed": job.seed,
                         "round": r["k"] + 1, "pool_share": r["share"], "stratum": name, "n": int(sel.sum()),
                         STRATUM_METRIC: float(err[sel].mean()) if sel.any() else float("nan"),
                         "covered": float(covered[sel].mean()) if sel.any() else float("nan"),
                         "overall": float(err.mean())})
    return rows


def run_strata(lake: Lake | str, *, seeds: Sequence[int] = (0, 1, 2), alphas: Sequence[float] = (0.0, 0.4, 1.0),
               beta: float = 0.2, pool_shares: Sequence[float] = POOL_SHARES,
               train_config: TrainConfig | None = None, model: str = "mlp", workers: int = 1,
               split: str = "auto") -> list[dict[str, Any]]:
    """Random selection and active selection at each α (one β), grown in rounds as in
    :func:`curation.experiment.run_experiment` (same splits, selection seeds and training), scored
    per stratum of the test split. One row per (policy, α, seed, pool size, stratum)."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    sp = experiment_splits(lake, split=split)
    train, test = sp.train, sp.test
    shares = tuple(sorted(pool_shares))
    ctx = ExperimentContext(train, test, None, tuple(max(1, round(s * len(train))) for s in shares), shares,
                            replace(train_config or EXPERIMENT_TRAIN), model=model,
                            strata=frequency_strata(test.cluster_id, train.cluster_id))
    jobs = [Job(RANDOM, None, None, s) for s in seeds] + [Job(ACTIVE, a, beta, s) for s in seeds for a in alphas]
    rows = run_jobs(ctx, strata_job, jobs, workers, label="strata")
    rows.sort(key=lambda r: (r["policy"], -1.0 if r["alpha"] is None else r["alpha"], r["seed"], r["round"],
                             [s[0] for s in STRATA].index(r["stratum"])))
    return rows


def _paired(rows: list[dict[str, Any]], key: str, policy: str, alpha: float | None, share: float,
            stratum: str) -> dict[int, float]:
    return {r["seed"]: r[key] for r in rows if r["policy"] == policy and r["alpha"] == alpha
            and r["pool_share"] == share and r["stratum"] == stratum}


def summarise_strata(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (pool size, stratum): its share of the test split, random's mean error and coverage, and
    per α the paired difference to random (mean ± SE over seeds), its coverage and its contribution
    to the overall difference (share × difference)."""
    alphas = sorted({r["alpha"] for r in rows if r["policy"] == ACTIVE})
    out = []
    for share in sorted({r["pool_share"] for r in rows}):
        n_all = sum(r["n"] for r in rows if r["policy"] == RANDOM and r["pool_share"] == share
                    and r["seed"] == min(x["seed"] for x in rows))
        for name, _, _ in STRATA:
            rnd = _paired(rows, STRATUM_METRIC, RANDOM, None, share, name)
            n = next(r["n"] for r in rows if r["pool_share"] == share and r["stratum"] == name)
            rec: dict[str, Any] = {"pool_share": share, "stratum": name, "n": n, "test_share": n / max(n_all, 1),
                                   "random": float(np.mean(list(rnd.values()))) if n else float("nan"),
                                   "random_covered": float(np.mean(list(
                                       _paired(rows, "covered", RANDOM, None, share, name).values()))),
                                   "active": {}}
            for a in alphas:
                act = _paired(rows, STRATUM_METRIC, ACTIVE, a, share, name)
                d = [act[s] - rnd[s] for s in sorted(rnd) if s in act]
                cov = _paired(rows, "covered", ACTIVE, a, share, name)
                rec["active"][a] = {"diff": float(np.mean(d)) if n and d else float("nan"),
                                    "se": se(d) if n and d else float("nan"),
                                    "covered": float(np.mean(list(cov.values()))),
                                    "contribution": rec["test_share"] * float(np.mean(d)) if n and d else 0.0}
            out.append(rec)
    return out


def strata_markdown(rows: list[dict[str, Any]]) -> str:
    """The breakdown as a markdown table (one line per pool size and stratum)."""
    summ = summarise_strata(rows)
    alphas = sorted({r["alpha"] for r in rows if r["policy"] == ACTIVE})
    head = ["pool", "stratum (train states in cluster)", "test share", "random minADE_5", "random covered"]
    for a in alphas:
        head += [f"α={a:g} − random", f"α={a:g} covered", f"α={a:g} contribution"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    bounds = {name: (lo, hi) for name, lo, hi in STRATA}
    for s in summ:
        lo, hi = bounds[s["stratum"]]
        label = f"{s['stratum']} ({lo}" + (f"–{int(hi) - 1})" if math.isfinite(hi) and hi - lo > 1 else
                                            ")" if hi - lo == 1 else "+)")
        cells = [f"{s['pool_share']:.0%}", label, f"{s['test_share']:.1%}", f"{s['random']:.3f}",
                 f"{s['random_covered']:.0%}"]
        for a in alphas:
            x = s["active"][a]
            cells += [f"{x['diff']:+.3f} ± {x['se']:.3f}", f"{x['covered']:.0%}", f"{x['contribution']:+.4f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
