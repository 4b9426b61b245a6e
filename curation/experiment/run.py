"""The paper's experiment (SPEC §10), simulated with an oracle annotator.

Every state of the lake already has its ground-truth future, so "annotating" a state is free: the
loop is select → (oracle) label → retrain from scratch → evaluate on the fixed test split.

- splits, by a stable hash of ``log_id`` (:func:`split_masks`): the fixed test split of SPEC §9
  (hash unit < ``test_share``), a validation split (``test_share`` ≤ unit < ``test_share + val_share``)
  and the training split (the rest). Selection sees only the training split, for every policy; the
  validation states are never selectable and never scored as test (they are annotated once, up front,
  and only the validation schedule reads them). Clusters come from the lake (clustered over all
  states); ``is_singleton`` is recomputed inside the training split (a cluster whose other members
  are all test or validation states is a singleton there), as ``select`` requires;
- pools of ``pool_shares`` (10 … 50 %) of the training split, grown in rounds from an empty pool:
  round k selects ``N_k − |pool|`` states with SPEC §6 ``select`` (α, β, seed) given the pool so far;
- policies: ``active`` (every α × β of the sweep), ``random`` (uniform, nested pools of the same
  sizes), ``schedule-share`` (α from the pool size: :func:`scheduled_alpha`) and ``schedule-val``
  (α chosen per round on the validation split: :func:`_run_job`, docs/decisions/0009);
- at every pool size a model is trained from scratch (same :class:`TrainConfig` and seed for every
  policy) and scored on every test state (and on every validation state, ``val_minADE_5``).
  ``model="knn"`` replaces the reference predictor by the 10-nearest-neighbour predictor of
  :mod:`curation.experiment.knn`.
"""

from __future__ import annotations

import csv
import logging
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from curation.experiment.knn import KnnPredictor
from curation.lake import Lake
from curation.retrain.baseline import constant_velocity
from curation.retrain.data import StateArrays, load_states
from curation.splits import DEFAULT_TEST_SHARE, DEFAULT_VAL_SHARE, split_masks
from curation.retrain.metrics import compute_metrics, per_agent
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
MODELS = ("mlp", "knn")
RANDOM, ACTIVE, SCHEDULE_SHARE, SCHEDULE_VAL = "random", "active", "schedule-share", "schedule-val"
SCHEDULES = (SCHEDULE_SHARE, SCHEDULE_VAL)
#: the validation schedule picks the candidate with the lowest mean of this metric on the validation split
VAL_METRIC = "minADE_5"

#: the experiment's training budget: a fixed number of epochs (steps grow with the pool), the
#: learning rate and batch measured in docs/benchmarks/experiment.md
EXPERIMENT_TRAIN = TrainConfig(epochs=30, min_steps=800, batch_size=512, lr=3e-3,
                               model=ModelConfig(hidden=128, layers=2))
QUICK_TRAIN = TrainConfig(epochs=1, min_steps=120, batch_size=256, model=ModelConfig(hidden=64, layers=2))

REPORT_METRICS = ("minADE_1", "minADE_5", "minADE_10", "minFDE_1", "minFDE_5", "MissRate_2_5", "MissRate_2_10")


#: strata of test states by the number of training-split states in their cluster: (name, lo, hi), lo ≤ n < hi
STRATA: tuple[tuple[str, int, float], ...] = (
    ("unseen", 0, 1), ("rare", 1, 10), ("mid", 10, 100), ("common", 100, math.inf))
#: the per-stratum metric; each row also has ``{STRATUM_METRIC}_{name}`` per stratum and
#: ``{STRATUM_METRIC}_balanced``, the mean over the non-empty strata with equal weight
STRATUM_METRIC = "minADE_5"


def frequency_strata(test_cluster: np.ndarray, train_cluster: np.ndarray) -> np.ndarray:
    """(n_test,) int: the index in :data:`STRATA` of each test state, by how many training states
    share its cluster."""
    ids, counts = np.unique(np.asarray(train_cluster), return_counts=True)
    tc = np.asarray(test_cluster)
    n_train = np.zeros(tc.shape, np.int64)
    if len(ids):
        pos = np.minimum(np.searchsorted(ids, tc), len(ids) - 1)
        hit = ids[pos] == tc
        n_train[hit] = counts[pos[hit]]
    out = np.full(tc.shape, -1, np.int64)
    for i, (_, lo, hi) in enumerate(STRATA):
        out[(n_train >= lo) & (n_train < hi)] = i
    assert (out >= 0).all()
    return out


def stratum_scores(err: np.ndarray, strata: np.ndarray) -> dict[str, float]:
    """Per-stratum means of the per-state errors ``err`` (NaN for an empty stratum) and their
    equal-weight mean over the non-empty strata (``balanced``)."""
    out = {}
    for i, (name, _, _) in enumerate(STRATA):
        sel = strata == i
        out[f"{STRATUM_METRIC}_{name}"] = float(err[sel].mean()) if sel.any() else float("nan")
    vals = [v for v in out.values() if np.isfinite(v)]
    out[f"{STRATUM_METRIC}_balanced"] = float(np.mean(vals)) if vals else float("nan")
    return out


def scheduled_alpha(pool_share: float, slope: float = 2.0) -> float:
    """The pool-share schedule: α = min(1, slope · pool share after the round) — typical data first,
    novel data as the pool grows (0.2, 0.4, … 1.0 at 10 … 50 % with the default slope 2)."""
    return float(min(1.0, max(0.0, slope * pool_share)))


@dataclass(frozen=True)
class Job:
    policy: str  # 'active' | 'random' | 'schedule-share' | 'schedule-val'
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


def fit_model(pool: StateArrays, model: str, train_config: TrainConfig, seed: int) -> Any:
    """Train the experiment's model on ``pool``; the result has ``predict(past, v, a, h)``."""
    if model == "knn":
        return KnnPredictor(10).fit(pool.past, pool.v, pool.a, pool.h, pool.fut)
    return train_reference(pool.past, pool.v, pool.a, pool.h, pool.fut, replace(train_config, seed=seed))


def _score(model: Any, s: StateArrays, strata: np.ndarray | None = None) -> dict[str, float]:
    """The SPEC §9 metrics of ``model`` on ``s``; with ``strata`` (one code per state) also
    :func:`stratum_scores`."""
    pred, prob = model.predict(s.past, s.v, s.a, s.h)
    if strata is None:
        return compute_metrics(pred, prob, s.fut)
    per = per_agent(pred, prob, s.fut)
    return {k: float(v.mean()) for k, v in per.items()} | stratum_scores(per[STRATUM_METRIC], strata)


# ---- worker side (globals set once per worker process by the pool initializer) -----------------
_TRAIN: StateArrays | None = None
_TEST: StateArrays | None = None
_VAL: StateArrays | None = None
_SINGLE: np.ndarray | None = None
_CFG: dict[str, Any] = {}


def _setup(train: StateArrays, test: StateArrays, val: StateArrays | None, cfg: dict[str, Any]) -> None:
    global _TRAIN, _TEST, _VAL, _SINGLE, _CFG
    _TRAIN, _TEST, _VAL, _CFG = train, test, val, cfg
    _, inv, counts = np.unique(train.cluster_id, return_inverse=True, return_counts=True)
    _SINGLE = counts[inv] == 1


def _rounds(job: Job) -> Iterator[dict[str, Any]]:
    """The rounds of one (policy, α, β, seed), one dict per pool size: the round ``k`` (0-based),
    its ``size`` and ``share``, the ``labeled`` mask after it, the ``model`` trained on that pool, the
    selection's ``reasons`` counts, the round's ``alpha``, and for ``schedule-val`` the chosen
    candidate's ``val_score`` and every candidate's ``scores``; ``seconds`` of selection + training.

    ``schedule-val``: at round k, for every candidate α, select the round's budget (same β and
    selection seed as the fixed-α jobs) given the pool so far, train the round's model on
    pool ∪ selection and score it on the validation split; keep the candidate with the lowest
    validation minADE_5 (ties: the lower α) — its selection and its model."""
    assert _TRAIN is not None and _SINGLE is not None
    train, val = _TRAIN, _VAL
    n = len(train)
    sizes: list[int] = _CFG["sizes"]
    shares: list[float] = _CFG["shares"]
    tcfg: TrainConfig = _CFG["train_config"]
    kind: str = _CFG["model"]
    labeled = np.zeros(n, bool)
    order = np.random.default_rng([job.seed, 7]).permutation(n)  # random policy: nested prefixes
    for k, (size, share) in enumerate(zip(sizes, shares, strict=True)):
        budget = size - int(labeled.sum())
        reasons: dict[str, int] = {}
        alpha = job.alpha
        scores = ""
        val_score: float | None = None
        t0 = time.perf_counter()
        if job.policy == RANDOM:
            labeled[order[:size]] = True
            model = fit_model(train.take(np.flatnonzero(labeled)), kind, tcfg, job.seed)
        elif job.policy == SCHEDULE_VAL:
            if val is None:
                raise ValueError("the validation schedule needs a non-empty validation split")
            best: tuple[float, float, np.ndarray, Any, dict[str, int]] | None = None
            parts = []
            for cand in _CFG["candidates"]:
                sel = select(train.state_id, train.cluster_id, _SINGLE, labeled, budget, cand, job.beta,
                             seed=job.seed * 1000 + k)
                trial = labeled.copy()
                trial[sel.indices] = True
                m = fit_model(train.take(np.flatnonzero(trial)), kind, tcfg, job.seed)
                v = _score(m, val)[VAL_METRIC]
                parts.append(f"{cand:g}:{v:.4f}")
                if best is None or v < best[0]:
                    best = (v, cand, trial, m, sel.counts())
            assert best is not None
            val_score, alpha, labeled, model, reasons = best
            scores = " ".join(parts)
        else:
            if job.policy == SCHEDULE_SHARE:
                alpha = scheduled_alpha(share, _CFG["schedule_slope"])
            sel = select(train.state_id, train.cluster_id, _SINGLE, labeled, budget, alpha, job.beta,
                         seed=job.seed * 1000 + k)
            labeled[sel.indices] = True
            reasons = sel.counts()
            model = fit_model(train.take(np.flatnonzero(labeled)), kind, tcfg, job.seed)
        yield {"k": k, "size": size, "share": share, "labeled": labeled, "model": model, "reasons": reasons,
               "alpha": alpha, "val_score": val_score, "scores": scores, "seconds": time.perf_counter() - t0}


def _run_job(job: Job) -> list[dict[str, Any]]:
    """All rounds of one (policy, α, β, seed) (:func:`_rounds`), scored on the test split: one row
    per pool size."""
    assert _TEST is not None
    test, val = _TEST, _VAL
    rows = []
    for r in _rounds(job):
        reasons = r["reasons"]
        m = _score(r["model"], test, _CFG.get("strata"))
        val_score = r["val_score"]
        rows.append({"policy": job.policy, "alpha": r["alpha"], "beta": job.beta, "seed": job.seed,
                     "round": r["k"] + 1, "pool_share": r["share"], "pool_size": int(r["labeled"].sum()),
                     "test_states": len(test),
                     "novel_picks": reasons.get("novel_cluster", 0) + reasons.get("novel_singleton", 0),
                     "familiar_picks": reasons.get("familiar", 0), "random_fill_picks": reasons.get("random_fill", 0),
                     "train_seconds": round(r["seconds"], 3), **m,
                     "val_minADE_5": (val_score if val_score is not None else
                                      _score(r["model"], val)["minADE_5"] if val is not None else float("nan")),
                     "val_candidates": r["scores"]})
    return rows


def experiment_splits(lake: Lake, test_share: float = DEFAULT_TEST_SHARE, val_share: float = DEFAULT_VAL_SHARE
                      ) -> tuple[StateArrays, StateArrays, StateArrays | None]:
    """(train, test, val) states of the clustered lake by :func:`split_masks` (val None when empty)."""
    states = load_states(lake)
    if (states.cluster_id < 0).any():
        raise ValueError(f"{int((states.cluster_id < 0).sum())} states have no cluster_id: run `curation cluster`")
    test_mask, val_mask = split_masks(states.log_id, test_share, val_share)
    train = states.take(np.flatnonzero(~test_mask & ~val_mask))
    test = states.take(np.flatnonzero(test_mask))
    val = states.take(np.flatnonzero(val_mask)) if val_mask.any() else None
    if len(test) == 0 or len(train) == 0:
        raise ValueError(f"need both train and test logs, got {len(train)} train / {len(test)} test states")
    return train, test, val


def _sort_key(r: dict[str, Any]) -> tuple[Any, ...]:
    return (r["policy"], r["alpha"] if r["policy"] == ACTIVE else -1.0,
            r["beta"] if r["beta"] is not None else -1.0, r["seed"], r["round"])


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
    val_share: float = DEFAULT_VAL_SHARE,
    schedule_slope: float = 2.0,
    schedule_beta: float = 0.2,
    schedule_candidates: Sequence[float] | None = None,
    model: str = "mlp",
    workers: int = 1,
    progress: Callable[[int, int, str], None] | None = None,
) -> ExperimentResult:
    """Run the sweep and write ``runs.csv``, ``table.md``, ``summary.json`` and the figures to
    ``out_dir`` (default ``<lake>/experiments/<timestamp>``). ``quick`` uses α ∈ {0, .5, 1},
    β ∈ {.4, 1}, pools of 10 and 20 %, one seed and a small, short model (unless the arguments say
    otherwise). The validation schedule's candidates default to the sweep's α values; it is left out
    (with a warning) when the validation split is empty or ``val_share`` is 0."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    t_all = time.perf_counter()
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    if quick:
        alphas = alphas if alphas is not None else QUICK_ALPHAS
        betas = betas if betas is not None else QUICK_BETAS
        pool_shares = pool_shares if pool_shares is not None else QUICK_POOL_SHARES
        seeds = seeds if seeds != (0, 1, 2) else (0,)
        train_config = train_config or QUICK_TRAIN
    alphas = tuple(alphas if alphas is not None else ALPHAS)
    betas = tuple(betas if betas is not None else BETAS)
    candidates = tuple(sorted(schedule_candidates if schedule_candidates is not None else alphas))
    shares = tuple(sorted(pool_shares if pool_shares is not None else POOL_SHARES))
    if not shares or not all(0 < s <= 1 for s in shares):
        raise ValueError(f"pool_shares must be in (0, 1], got {shares}")
    if not candidates or not all(0 <= a <= 1 for a in candidates):
        raise ValueError(f"schedule_candidates must be in [0, 1], got {candidates}")
    tcfg = train_config or EXPERIMENT_TRAIN
    out = Path(out_dir) if out_dir is not None else lake.root / "experiments" / time.strftime("%Y%m%dT%H%M%S")
    out.mkdir(parents=True, exist_ok=True)

    train, test, val = experiment_splits(lake, test_share, val_share)
    sizes = [max(1, round(s * len(train))) for s in shares]
    cfg = {"sizes": sizes, "shares": list(shares), "train_config": tcfg, "schedule_slope": schedule_slope,
           "candidates": candidates, "model": model, "strata": frequency_strata(test.cluster_id, train.cluster_id)}

    jobs = []
    if val is not None:  # the longest jobs first, so that they do not finish last
        jobs += [Job(SCHEDULE_VAL, None, schedule_beta, s) for s in seeds]
    else:
        log.warning("experiment: empty validation split (val_share %s): no validation schedule", val_share)
    jobs += [Job(RANDOM, None, None, s) for s in seeds]
    jobs += [Job(SCHEDULE_SHARE, None, schedule_beta, s) for s in seeds]
    jobs += [Job(ACTIVE, a, b, s) for s in seeds for a in alphas for b in betas]
    log.info("experiment: %d train / %d validation / %d test states, %d jobs × %d pool sizes, model %s",
             len(train), 0 if val is None else len(val), len(test), len(jobs), len(sizes), model)
    rows: list[dict[str, Any]] = []
    if workers <= 1:
        _setup(train, test, val, cfg)
        for i, job in enumerate(jobs):
            rows += _run_job(job)
            if progress is not None:
                progress(i + 1, len(jobs), "experiment")
    else:
        # spawned, not forked: a fork of a process whose DuckDB, numba or torch thread pools are
        # running can deadlock in the child; the arrays are sent once to each worker
        with mp.get_context("spawn").Pool(workers, initializer=_setup, initargs=(train, test, val, cfg)) as pool:
            for i, r in enumerate(pool.imap_unordered(_run_job, jobs)):
                rows += r
                if progress is not None:
                    progress(i + 1, len(jobs), "experiment")
    rows.sort(key=_sort_key)
    cv_pred, cv_prob = constant_velocity(test.v, test.h)
    info = {"lake": str(lake.root), "model": model, "train_states": len(train), "test_states": len(test),
            "val_states": 0 if val is None else len(val), "train_logs": len(set(train.log_id.tolist())),
            "test_logs": len(set(test.log_id.tolist())),
            "val_logs": 0 if val is None else len(set(val.log_id.tolist())),
            "test_share": test_share, "val_share": val_share,
            "clusters_in_train": int(np.unique(train.cluster_id).size), "pool_sizes": sizes,
            "test_strata": {name: int((cfg["strata"] == i).sum()) for i, (name, _, _) in enumerate(STRATA)},
            "pool_shares": list(shares), "alphas": list(alphas), "betas": list(betas), "seeds": list(seeds),
            "schedule_share": f"alpha = min(1, {schedule_slope} * pool share), beta = {schedule_beta}",
            "schedule_val": (f"alpha per round = argmin of validation {VAL_METRIC} over {list(candidates)}, "
                             f"beta = {schedule_beta}") if val is not None else None,
            "schedule_beta": schedule_beta, "schedule_candidates": list(candidates),
            "train_config": asdict(tcfg) if model == "mlp" else {"knn_k": 10},
            "constant_velocity": compute_metrics(cv_pred, cv_prob, test.fut),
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
