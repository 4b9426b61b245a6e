"""The paper's experiment (SPEC §10), simulated with an oracle annotator.

Every state of the lake already has its ground-truth future, so "annotating" a state is free: the
loop is select → (oracle) label → retrain from scratch → evaluate on the fixed test split.

- training split: the states of the non-test logs (:func:`curation.retrain.data.test_split_mask`);
  selection sees only them. Clusters come from the lake (clustered over all states); ``is_singleton``
  is recomputed inside the training split (a cluster whose other members are all test states is a
  singleton there), as ``select`` requires;
- pools of ``pool_shares`` (10 … 50 %) of the training split, grown in rounds from an empty pool:
  round k selects ``N_k − |pool|`` states with SPEC §6 ``select`` (α, β, seed) given the pool so far;
- policies: ``active`` (every α × β of the sweep), ``random`` (uniform, nested pools of the same
  sizes) and ``schedule`` (α picked per round without a sweep: :func:`scheduled_alpha`);
- at every pool size a model is trained from scratch (same :class:`TrainConfig` and seed for every
  policy) and scored on every test state.
"""

from __future__ import annotations

import csv
import logging
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from curation.lake import Lake
from curation.retrain.data import DEFAULT_TEST_SHARE, StateArrays, load_states, test_split_mask
from curation.retrain.metrics import compute_metrics
from curation.retrain.baseline import constant_velocity
from curation.retrain.model import ModelConfig
from curation.retrain.training import TrainConfig, train_reference
from curation.select.algorithm import select

log = logging.getLogger(__name__)

ALPHAS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
BETAS = (0.2, 0.4, 0.6, 0.8, 1.0)
POOL_SHARES = (0.1, 0.2, 0.3, 0.4, 0.5)
QUICK_ALPHAS = (0.0, 0.5, 1.0)
QUICK_BETAS = (0.4, 1.0)
QUICK_POOL_SHARES = (0.1, 0.2)

#: the experiment's training budget: every model gets the same number of gradient steps
EXPERIMENT_TRAIN = TrainConfig(epochs=1, min_steps=800, batch_size=256)
QUICK_TRAIN = TrainConfig(epochs=1, min_steps=120, batch_size=256, model=ModelConfig(hidden=64, layers=2))

REPORT_METRICS = ("minADE_1", "minADE_5", "minADE_10", "minFDE_1", "minFDE_5", "MissRate_2_5", "MissRate_2_10")


def scheduled_alpha(pool_share: float, slope: float = 2.0) -> float:
    """The novelty schedule: α = min(1, slope · pool share after the round) — typical data first,
    novel data as the pool grows (0.2, 0.4, … 1.0 at 10 … 50 % with the default slope 2)."""
    return float(min(1.0, max(0.0, slope * pool_share)))


@dataclass(frozen=True)
class Job:
    policy: str  # 'active' | 'random' | 'schedule'
    alpha: float | None
    beta: float | None
    seed: int


@dataclass
class ExperimentResult:
    """rows: one dict per (policy, α, β, seed, pool size) with the test metrics; files written."""

    rows: list[dict[str, Any]]
    out_dir: Path
    files: dict[str, str] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


# ---- worker side (globals set once per worker process by the pool initializer) -----------------
_TRAIN: StateArrays | None = None
_TEST: StateArrays | None = None
_SINGLE: np.ndarray | None = None
_CFG: dict[str, Any] = {}


def _setup(train: StateArrays, test: StateArrays, cfg: dict[str, Any]) -> None:
    global _TRAIN, _TEST, _SINGLE, _CFG
    _TRAIN, _TEST, _CFG = train, test, cfg
    _, inv, counts = np.unique(train.cluster_id, return_inverse=True, return_counts=True)
    _SINGLE = counts[inv] == 1


def _run_job(job: Job) -> list[dict[str, Any]]:
    assert _TRAIN is not None and _TEST is not None and _SINGLE is not None
    train, test = _TRAIN, _TEST
    n = len(train)
    sizes: list[int] = _CFG["sizes"]
    shares: list[float] = _CFG["shares"]
    tcfg: TrainConfig = _CFG["train_config"]
    labeled = np.zeros(n, bool)
    order = np.random.default_rng([job.seed, 7]).permutation(n)  # random policy: nested prefixes
    rows = []
    for k, (size, share) in enumerate(zip(sizes, shares, strict=True)):
        budget = size - int(labeled.sum())
        reasons: dict[str, int] = {}
        alpha = job.alpha
        if job.policy == "random":
            labeled[order[:size]] = True
        else:
            if job.policy == "schedule":
                alpha = scheduled_alpha(share, _CFG["schedule_slope"])
            sel = select(train.state_id, train.cluster_id, _SINGLE, labeled, budget, alpha, job.beta,
                         seed=job.seed * 1000 + k)
            labeled[sel.indices] = True
            reasons = sel.counts()
        idx = np.flatnonzero(labeled)
        t0 = time.perf_counter()
        model = train_reference(train.past[idx], train.v[idx], train.a[idx], train.h[idx], train.fut[idx],
                                replace(tcfg, seed=job.seed))
        secs = time.perf_counter() - t0
        pred, prob = model.predict(test.past, test.v, test.a, test.h)
        m = compute_metrics(pred, prob, test.fut)
        rows.append({"policy": job.policy, "alpha": alpha, "beta": job.beta, "seed": job.seed, "round": k + 1,
                     "pool_share": share, "pool_size": int(idx.size), "test_states": len(test),
                     "novel_picks": reasons.get("novel_cluster", 0) + reasons.get("novel_singleton", 0),
                     "familiar_picks": reasons.get("familiar", 0), "random_fill_picks": reasons.get("random_fill", 0),
                     "train_seconds": round(secs, 3), **m})
    return rows


# ---- driver ----------------------------------------------------------------------------------
def run_experiment(
    lake: Lake | str,
    quick: bool = False,
    seeds: Sequence[int] = (0, 1, 2),
    *,
    alphas: Sequence[float] | None = None,
    betas: Sequence[float] | None = None,
    pool_shares: Sequence[float] | None = None,
    train_config: TrainConfig | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    test_share: float = DEFAULT_TEST_SHARE,
    schedule_slope: float = 2.0,
    schedule_beta: float = 0.6,
    workers: int = 1,
    progress: Callable[[int, int, str], None] | None = None,
) -> ExperimentResult:
    """Run the sweep and write ``runs.csv``, ``table.md`` and ``experiment_minade5.png`` to ``out_dir``
    (default ``<lake>/experiments/<timestamp>``). ``quick`` uses α ∈ {0, .5, 1}, β ∈ {.4, 1}, pools of
    10 and 20 %, one seed and a small, short model (unless the arguments say otherwise)."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    t_all = time.perf_counter()
    if quick:
        alphas = alphas if alphas is not None else QUICK_ALPHAS
        betas = betas if betas is not None else QUICK_BETAS
        pool_shares = pool_shares if pool_shares is not None else QUICK_POOL_SHARES
        seeds = seeds if seeds != (0, 1, 2) else (0,)
        train_config = train_config or QUICK_TRAIN
    alphas = tuple(alphas if alphas is not None else ALPHAS)
    betas = tuple(betas if betas is not None else BETAS)
    shares = tuple(sorted(pool_shares if pool_shares is not None else POOL_SHARES))
    if not shares or not all(0 < s <= 1 for s in shares):
        raise ValueError(f"pool_shares must be in (0, 1], got {shares}")
    tcfg = train_config or EXPERIMENT_TRAIN
    out = Path(out_dir) if out_dir is not None else lake.root / "experiments" / time.strftime("%Y%m%dT%H%M%S")
    out.mkdir(parents=True, exist_ok=True)

    states = load_states(lake)
    if (states.cluster_id < 0).any():
        raise ValueError(f"{int((states.cluster_id < 0).sum())} states have no cluster_id: run `curation cluster`")
    test_mask = test_split_mask(states.log_id.tolist(), test_share)
    train, test = states.take(np.flatnonzero(~test_mask)), states.take(np.flatnonzero(test_mask))
    if len(test) == 0 or len(train) == 0:
        raise ValueError(f"need both train and test logs, got {len(train)} train / {len(test)} test states")
    sizes = [max(1, round(s * len(train))) for s in shares]
    cfg = {"sizes": sizes, "shares": list(shares), "train_config": tcfg, "schedule_slope": schedule_slope}

    jobs = [Job("random", None, None, s) for s in seeds]
    jobs += [Job("schedule", None, schedule_beta, s) for s in seeds]
    jobs += [Job("active", a, b, s) for s in seeds for a in alphas for b in betas]
    log.info("experiment: %d train / %d test states, %d jobs × %d pool sizes", len(train), len(test), len(jobs),
             len(sizes))
    rows: list[dict[str, Any]] = []
    if workers <= 1:
        _setup(train, test, cfg)
        for i, job in enumerate(jobs):
            rows += _run_job(job)
            if progress is not None:
                progress(i + 1, len(jobs), "experiment")
    else:
        # spawned, not forked: a fork of a process whose DuckDB, numba or torch thread pools are
        # running can deadlock in the child; the arrays are sent once to each worker
        with mp.get_context("spawn").Pool(workers, initializer=_setup, initargs=(train, test, cfg)) as pool:
            for i, r in enumerate(pool.imap_unordered(_run_job, jobs)):
                rows += r
                if progress is not None:
                    progress(i + 1, len(jobs), "experiment")
    rows.sort(key=lambda r: (r["policy"], r["alpha"] if r["alpha"] is not None else -1,
                             r["beta"] if r["beta"] is not None else -1, r["seed"], r["round"]))
    cv_pred, cv_prob = constant_velocity(test.v, test.h)
    info = {"lake": str(lake.root), "train_states": len(train), "test_states": len(test),
            "train_logs": len(set(train.log_id.tolist())), "test_logs": len(set(test.log_id.tolist())),
            "clusters_in_train": int(np.unique(train.cluster_id).size), "pool_sizes": sizes,
            "pool_shares": list(shares), "alphas": list(alphas), "betas": list(betas), "seeds": list(seeds),
            "schedule": f"alpha = min(1, {schedule_slope} * pool share), beta = {schedule_beta}",
            "train_config": asdict(tcfg), "constant_velocity": compute_metrics(cv_pred, cv_prob, test.fut),
            "seconds": round(time.perf_counter() - t_all, 1), "workers": workers}
    from curation.experiment.report import write_outputs

    files = write_outputs(rows, out, info)
    return ExperimentResult(rows, out, files, info)


def se(values: Sequence[float]) -> float:
    """Standard error of the mean (0 for a single value)."""
    v = np.asarray(values, np.float64)
    return float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else 0.0


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    keys = list(rows[0]) if rows else []
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
