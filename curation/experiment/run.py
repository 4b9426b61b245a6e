"""The paper's experiment (SPEC §10), simulated with an oracle annotator.

Every state of the lake already has its ground-truth future, so "annotating" a state is free: the
loop is select → (oracle) label → retrain from scratch → evaluate on the fixed test split.

- splits (:func:`experiment_splits`): the dataset's official split where an import recorded one
  (``<lake>/splits/``: e.g. the nuScenes prediction challenge's train / train_val / val, Argoverse 2's
  train / val), otherwise a stable hash of ``log_id`` (:func:`split_masks`): the fixed test split of
  SPEC §9 (hash unit < ``test_share``), a validation split (``test_share`` ≤ unit < ``test_share +
  val_share``) and the training split (the rest). Selection sees only the training split, for every
  policy; the validation states are never selectable and never scored as test (they are annotated
  once, up front, and only the validation schedule reads them). Clusters come from the lake
  (clustered over all states); ``is_singleton`` is recomputed inside the training split (a cluster
  whose other members are all test or validation states is a singleton there), as ``select`` requires;
- pools of ``pool_shares`` (10 … 50 %) of the training split, grown in rounds from an empty pool:
  round k selects ``N_k − |pool|`` states with SPEC §6 ``select`` (α, β, seed) given the pool so far;
- policies: ``active`` (every α × β of the sweep), ``random`` (uniform, nested pools of the same
  sizes), ``schedule-share`` (α from the pool size: :func:`scheduled_alpha`) and ``schedule-val``
  (α chosen per round on the validation split: :func:`rounds`, docs/decisions/0009);
- at every pool size a model is trained from scratch (same :class:`TrainConfig` and seed for every
  policy) and scored on every test state (and on every validation state, ``val_minADE_5``).
  ``model="knn"`` replaces the reference predictor by the 10-nearest-neighbour predictor of
  :mod:`curation.experiment.knn`; ``command=`` by the user's own training (:mod:`.command`).

Every job function takes the :class:`~curation.experiment.context.ExperimentContext` it runs in;
:func:`curation.experiment.context.run_jobs` runs them here or in worker processes.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from curation.experiment.command import CommandPredictions, concat_states, fit_command
from curation.experiment.common import (
    ACTIVE,
    RANDOM,
    SCHEDULE_SHARE,
    SCHEDULE_VAL,
    SCHEDULES,
    STRATA,
    STRATUM_METRIC,
    frequency_strata,
    se,
    stratum_scores,
    write_csv,
)
from curation.experiment.context import ExperimentContext, run_jobs
from curation.experiment.knn import KnnPredictor
from curation.experiment.report import write_outputs
from curation.lake import Lake
from curation.retrain.baseline import constant_velocity
from curation.retrain.data import DEFAULT_TEST_SHARE, StateArrays, load_states, log_hash_unit
from curation.retrain.metrics import compute_metrics, per_agent
from curation.retrain.model import ModelConfig
from curation.retrain.training import TrainConfig, train_reference
from curation.select.algorithm import select

log = logging.getLogger(__name__)

__all__ = ["ACTIVE", "ALPHAS", "BETAS", "DEFAULT_SEEDS", "EXPERIMENT_TRAIN", "MODELS", "POOL_SHARES", "QUICK_SEEDS",
           "RANDOM", "SCHEDULES", "SCHEDULE_SHARE", "SCHEDULE_VAL", "SPLITS", "STRATA", "STRATUM_METRIC",
           "ExperimentContext", "ExperimentResult", "Job", "Splits", "experiment_splits", "fit_model",
           "frequency_strata", "predict", "rounds", "run_experiment", "run_job", "scheduled_alpha", "se", "split_masks", "stratum_scores", "write_csv"]

ALPHAS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
BETAS = (0.2, 0.4, 0.6, 0.8, 1.0)
POOL_SHARES = (0.1, 0.2, 0.3, 0.4, 0.5)
QUICK_ALPHAS = (0.0, 0.5, 1.0)
QUICK_BETAS = (0.4, 1.0)
QUICK_POOL_SHARES = (0.1, 0.2)
#: seeds of the summary table (10: the paired difference's 95 % interval is ± 2.26 SE) and of --quick
DEFAULT_SEEDS = tuple(range(10))
QUICK_SEEDS = (0, 1)
DEFAULT_VAL_SHARE = 0.1
MODELS = ("mlp", "knn")
#: auto: the dataset's official split where the import recorded one, else the log-hash split
SPLITS = ("auto", "official", "hash")
#: the validation schedule picks the candidate with the lowest mean of this metric on the validation split
VAL_METRIC = "minADE_5"

#: the experiment's training budget: a fixed number of epochs (steps grow with the pool), the
#: learning rate and batch measured in docs/benchmarks/experiment.md
EXPERIMENT_TRAIN = TrainConfig(epochs=30, min_steps=800, batch_size=512, lr=3e-3,
                               model=ModelConfig(hidden=128, layers=2))
QUICK_TRAIN = TrainConfig(epochs=1, min_steps=120, batch_size=256, model=ModelConfig(hidden=64, layers=2))

REPORT_METRICS = ("minADE_1", "minADE_5", "minADE_10", "minFDE_1", "minFDE_5", "MissRate_2_5", "MissRate_2_10")


def scheduled_alpha(pool_share: float, slope: float = 2.0) -> float:
    """The pool-share schedule: α = min(1, slope · pool share after the round) — typical data first,
    novel data as the pool grows (0.2, 0.4, … 1.0 at 10 … 50 % with the default slope 2)."""
    return float(min(1.0, max(0.0, slope * pool_share)))


def split_masks(log_ids: Sequence[str] | np.ndarray, test_share: float = DEFAULT_TEST_SHARE,
                val_share: float = DEFAULT_VAL_SHARE) -> tuple[np.ndarray, np.ndarray]:
    """(test, val): two disjoint (n,) bool masks by the sha256 hash unit u of each row's log
    (:func:`curation.retrain.data.log_hash_unit`): test ⇔ u < test_share (the SPEC §9 split, as
    :func:`curation.retrain.data.test_split_mask`), val ⇔ test_share ≤ u < test_share + val_share."""
    if not 0.0 <= test_share < 1.0:
        raise ValueError(f"test_share must be in [0, 1), got {test_share!r}")
    if not 0.0 <= val_share < 1.0 - test_share:
        raise ValueError(f"val_share must be in [0, 1 − test_share), got {val_share!r}")
    ids = np.asarray(log_ids, dtype=object)
    uniq, inv = np.unique(ids, return_inverse=True)
    u = np.array([log_hash_unit(str(s)) for s in uniq], np.float64)[inv.reshape(-1)]
    test = u < test_share
    return test, ~test & (u < test_share + val_share)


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


def predict(model: Any, s: StateArrays) -> tuple[np.ndarray, np.ndarray]:
    """pred (n, M, 12, 2), prob (n, M) of ``model`` (a trained predictor or the user command's
    predictions) on the states ``s``."""
    if isinstance(model, CommandPredictions):
        return model.predict_states(s)
    return model.predict(s.past, s.v, s.a, s.h)  # type: ignore[no-any-return]


def _score(model: Any, s: StateArrays, strata: np.ndarray | None = None) -> dict[str, float]:
    """The SPEC §9 metrics of ``model`` on ``s``; with ``strata`` (one code per state) also
    :func:`stratum_scores`."""
    pred, prob = predict(model, s)
    if strata is None:
        return compute_metrics(pred, prob, s.fut)
    per = per_agent(pred, prob, s.fut)
    return {k: float(v.mean()) for k, v in per.items()} | stratum_scores(per[STRATUM_METRIC], strata)


def _job_tag(job: Job) -> str:
    parts = [job.policy] + ([f"a{job.alpha:g}"] if job.alpha is not None else []) + \
        ([f"b{job.beta:g}"] if job.beta is not None else []) + [f"s{job.seed}"]
    return "-".join(parts)


def _fit(ctx: ExperimentContext, labeled: np.ndarray, seed: int, tag: str) -> Any:
    """The round's model, trained on the labeled training states: the user's command (run in
    ``<work_dir>/<tag>``, predicting every test and validation state) or the reference model."""
    pool = ctx.train.take(np.flatnonzero(labeled))
    if ctx.command is not None:
        assert ctx.work_dir is not None
        scored = ctx.test if ctx.val is None else concat_states([ctx.test, ctx.val])
        return fit_command(ctx.command, pool, scored, ctx.work_dir / tag)
    return fit_model(pool, ctx.model, ctx.train_config, seed)


def rounds(ctx: ExperimentContext, job: Job) -> Iterator[dict[str, Any]]:
    """The rounds of one (policy, α, β, seed), one dict per pool size: the round ``k`` (0-based),
    its ``size`` and ``share``, the ``labeled`` mask after it, the ``model`` trained on that pool, the
    selection's ``reasons`` counts, the round's ``alpha``, and for ``schedule-val`` the chosen
    candidate's ``val_score`` and every candidate's ``scores``; ``seconds`` of selection + training.

    ``schedule-val``: at round k, for every candidate α, select the round's budget (same β and
    selection seed as the fixed-α jobs) given the pool so far, train the round's model on
    pool ∪ selection and score it on the validation split; keep the candidate with the lowest
    validation minADE_5 (ties: the lower α) — its selection and its model."""
    train, val = ctx.train, ctx.val
    n = len(train)
    labeled = np.zeros(n, bool)
    order = np.random.default_rng([job.seed, 7]).permutation(n)  # random policy: nested prefixes
    tag = _job_tag(job)
    for k, (size, share) in enumerate(zip(ctx.sizes, ctx.shares, strict=True)):
        budget = size - int(labeled.sum())
        reasons: dict[str, int] = {}
        alpha = job.alpha
        scores = ""
        val_score: float | None = None
        t0 = time.perf_counter()
        if job.policy == RANDOM:
            labeled[order[:size]] = True
            model = _fit(ctx, labeled, job.seed, f"{tag}/round{k + 1}")
        elif job.policy == SCHEDULE_VAL:
            if val is None:
                raise ValueError("the validation schedule needs a non-empty validation split")
            best: tuple[float, float, np.ndarray, Any, dict[str, int]] | None = None
            parts = []
            for cand in ctx.candidates:
                sel = select(train.state_id, train.cluster_id, ctx.singleton, labeled, budget, cand, job.beta,
                             seed=job.seed * 1000 + k)
                trial = labeled.copy()
                trial[sel.indices] = True
                m = _fit(ctx, trial, job.seed, f"{tag}/round{k + 1}-a{cand:g}")
                v = _score(m, val)[VAL_METRIC]
                parts.append(f"{cand:g}:{v:.4f}")
                if best is None or v < best[0]:
                    best = (v, cand, trial, m, sel.counts())
            assert best is not None
            val_score, alpha, labeled, model, reasons = best
            scores = " ".join(parts)
        else:
            if job.policy == SCHEDULE_SHARE:
                alpha = scheduled_alpha(share, ctx.schedule_slope)
            sel = select(train.state_id, train.cluster_id, ctx.singleton, labeled, budget, alpha, job.beta,
                         seed=job.seed * 1000 + k)
            labeled[sel.indices] = True
            reasons = sel.counts()
            model = _fit(ctx, labeled, job.seed, f"{tag}/round{k + 1}")
        yield {"k": k, "size": size, "share": share, "labeled": labeled, "model": model, "reasons": reasons,
               "alpha": alpha, "val_score": val_score, "scores": scores, "seconds": time.perf_counter() - t0}


def run_job(ctx: ExperimentContext, job: Job) -> list[dict[str, Any]]:
    """All rounds of one (policy, α, β, seed) (:func:`rounds`), scored on the test split: one row
    per pool size."""
    test, val = ctx.test, ctx.val
    rows = []
    for r in rounds(ctx, job):
        reasons = r["reasons"]
        m = _score(r["model"], test, ctx.strata)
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


@dataclass(frozen=True)
class Splits:
    """The experiment's three splits and how they were made: ``kind`` ``official`` (the roles an
    import recorded under ``<lake>/splits/``, ``source`` naming the datasets) or ``log-hash``;
    ``validation`` says where the validation split came from; ``unassigned_states`` /
    ``unassigned_logs``: states of logs without an official role, left out of every split."""

    train: StateArrays
    test: StateArrays
    val: StateArrays | None
    kind: str
    source: str | None = None
    validation: str = "log-hash"
    unassigned_states: int = 0
    unassigned_logs: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "source": self.source, "validation": self.validation,
                "unassigned_states": self.unassigned_states, "unassigned_logs": self.unassigned_logs}


def _official_roles(lake: Lake, log_ids: np.ndarray) -> tuple[np.ndarray, str] | None:
    """(n,) role per state (``train`` / ``validation`` / ``test`` or None) from the lake's split
    files, and their sources; None when the lake has no split file."""
    from curation.importers import read_splits

    t = read_splits(lake)
    if t is None or t.num_rows == 0:
        return None
    by_log = {lid: role for lid, role in zip(t.column("log_id").to_pylist(), t.column("role").to_pylist(),
                                             strict=True) if role is not None}
    uniq, inv = np.unique(np.asarray(log_ids, dtype=object), return_inverse=True)
    roles = np.array([by_log.get(str(u)) for u in uniq], dtype=object)[inv.reshape(-1)]
    return roles, ", ".join(sorted(set(t.column("source").to_pylist())))


def experiment_splits(lake: Lake, test_share: float = DEFAULT_TEST_SHARE, val_share: float = DEFAULT_VAL_SHARE,
                      split: str = "auto") -> Splits:
    """The train, test and validation states of the clustered lake.

    ``split='auto'``: the dataset's official split where an import recorded one covering both
    training and test logs (``official``), else :func:`split_masks` (``hash``). With the official
    split, logs without a role are left out and counted; when it has no validation role, the
    validation split is the official training logs whose hash unit is below ``val_share``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    states = load_states(lake)
    if (states.cluster_id < 0).any():
        raise ValueError(f"{int((states.cluster_id < 0).sum())} states have no cluster_id: run `curation cluster`")
    official = _official_roles(lake, states.log_id) if split != "hash" else None
    usable = official is not None and {"train", "test"} <= set(official[0].tolist())
    if split == "official" and not usable:
        raise ValueError("no official split covers this lake's states (import a dataset that records one, "
                         "e.g. `curation import nuscenes --agents` with the prediction split)")
    if usable:
        assert official is not None
        roles, source = official
        test_mask = roles == "test"
        val_mask = roles == "validation"
        validation = "official"
        if not val_mask.any() and val_share > 0:
            u = _hash_units(states.log_id)
            val_mask = (roles == "train") & (u < val_share)
            validation = f"log-hash share {val_share:g} of the official training logs"
        train_mask = (roles == "train") & ~val_mask
        none = roles == None  # noqa: E711 (elementwise)
        kind, unassigned = "official", (int(none.sum()), len(set(states.log_id[none].tolist())))
    else:
        test_mask, val_mask = split_masks(states.log_id, test_share, val_share)
        train_mask = ~test_mask & ~val_mask
        kind, source, validation, unassigned = "log-hash", None, "log-hash", (0, 0)
    train = states.take(np.flatnonzero(train_mask))
    test = states.take(np.flatnonzero(test_mask))
    val = states.take(np.flatnonzero(val_mask)) if val_mask.any() else None
    if len(test) == 0 or len(train) == 0:
        raise ValueError(f"need both train and test logs, got {len(train)} train / {len(test)} test states "
                         f"({kind} split)")
    return Splits(train, test, val, kind, source, validation, *unassigned)


def _hash_units(log_ids: np.ndarray) -> np.ndarray:
    uniq, inv = np.unique(np.asarray(log_ids, dtype=object), return_inverse=True)
    return np.array([log_hash_unit(str(s)) for s in uniq], np.float64)[inv.reshape(-1)]


def _sort_key(r: dict[str, Any]) -> tuple[Any, ...]:
    return (r["policy"], r["alpha"] if r["policy"] == ACTIVE else -1.0,
            r["beta"] if r["beta"] is not None else -1.0, r["seed"], r["round"])


# ---- driver ----------------------------------------------------------------------------------
def run_experiment(
    lake: Lake | str,
    quick: bool = False,
    seeds: Sequence[int] | None = None,
    *,
    alphas: Sequence[float] | None = None,
    betas: Sequence[float] | None = None,
    pool_shares: Sequence[float] | None = None,
    train_config: TrainConfig | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    test_share: float = DEFAULT_TEST_SHARE,
    val_share: float = DEFAULT_VAL_SHARE,
    split: str = "auto",
    schedule_slope: float = 2.0,
    schedule_beta: float = 0.2,
    schedule_candidates: Sequence[float] | None = None,
    model: str = "mlp",
    command: str | None = None,
    workers: int = 1,
    progress: Callable[[int, int, str], None] | None = None,
) -> ExperimentResult:
    """Run the sweep and write ``runs.csv``, ``table.md``, ``summary.json`` and the figures to
    ``out_dir`` (default ``<lake>/experiments/<timestamp>``). Seeds default to :data:`DEFAULT_SEEDS`.
    ``quick`` uses α ∈ {0, .5, 1}, β ∈ {.4, 1}, pools of 10 and 20 %, :data:`QUICK_SEEDS` and a
    small, short model (unless the arguments say otherwise). ``split``: see
    :func:`experiment_splits`. ``command``: the user's training command (placeholders
    ``{train_manifest}``, ``{test_manifest}``, ``{output_dir}``, as ``curation retrain --command``),
    run once per pool in ``<out_dir>/command/…`` instead of training ``model``. The validation
    schedule's candidates default to the sweep's α values; it is left out (with a warning) when the
    validation split is empty or ``val_share`` is 0."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    t_all = time.perf_counter()
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    if command is not None and not command.strip():
        raise ValueError("the training command is empty")
    if quick:
        alphas = alphas if alphas is not None else QUICK_ALPHAS
        betas = betas if betas is not None else QUICK_BETAS
        pool_shares = pool_shares if pool_shares is not None else QUICK_POOL_SHARES
        seeds = seeds if seeds is not None else QUICK_SEEDS
        train_config = train_config or QUICK_TRAIN
    seeds = tuple(seeds if seeds is not None else DEFAULT_SEEDS)
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct and at least one, got {list(seeds)}")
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

    sp = experiment_splits(lake, test_share, val_share, split)
    train, test, val = sp.train, sp.test, sp.val
    sizes = tuple(max(1, round(s * len(train))) for s in shares)
    kind = "command" if command is not None else model
    ctx = ExperimentContext(train, test, val, sizes, shares, tcfg, model=kind, schedule_slope=schedule_slope,
                            candidates=candidates, strata=frequency_strata(test.cluster_id, train.cluster_id),
                            command=command, work_dir=out / "command" if command is not None else None)

    jobs = []
    if val is not None:  # the longest jobs first, so that they do not finish last
        jobs += [Job(SCHEDULE_VAL, None, schedule_beta, s) for s in seeds]
    else:
        log.warning("experiment: empty validation split (val_share %s): no validation schedule", val_share)
    jobs += [Job(RANDOM, None, None, s) for s in seeds]
    jobs += [Job(SCHEDULE_SHARE, None, schedule_beta, s) for s in seeds]
    jobs += [Job(ACTIVE, a, b, s) for s in seeds for a in alphas for b in betas]
    log.info("experiment: %s split, %d train / %d validation / %d test states, %d jobs × %d pool sizes, model %s",
             sp.kind, len(train), 0 if val is None else len(val), len(test), len(jobs), len(sizes), kind)
    rows = run_jobs(ctx, run_job, jobs, workers, progress)
    rows.sort(key=_sort_key)
    cv_pred, cv_prob = constant_velocity(test.v, test.h)
    assert ctx.strata is not None
    info = {"lake": str(lake.root), "model": kind, "command": command, "split": sp.to_dict(),
            "train_states": len(train), "test_states": len(test),
            "val_states": 0 if val is None else len(val), "train_logs": len(set(train.log_id.tolist())),
            "test_logs": len(set(test.log_id.tolist())),
            "val_logs": 0 if val is None else len(set(val.log_id.tolist())),
            "test_share": test_share, "val_share": val_share,
            "clusters_in_train": int(np.unique(train.cluster_id).size), "pool_sizes": list(sizes),
            "test_strata": {name: int((ctx.strata == i).sum()) for i, (name, _, _) in enumerate(STRATA)},
            "pool_shares": list(shares), "alphas": list(alphas), "betas": list(betas), "seeds": list(seeds),
            "schedule_share": f"alpha = min(1, {schedule_slope} * pool share), beta = {schedule_beta}",
            "schedule_val": (f"alpha per round = argmin of validation {VAL_METRIC} over {list(candidates)}, "
                             f"beta = {schedule_beta}") if val is not None else None,
            "schedule_beta": schedule_beta, "schedule_candidates": list(candidates),
            "train_config": (asdict(tcfg) if kind == "mlp" else {"knn_k": 10} if kind == "knn" else
                             {"command": command}),
            "constant_velocity": compute_metrics(cv_pred, cv_prob, test.fut),
            "seconds": round(time.perf_counter() - t_all, 1), "workers": workers}
    files = write_outputs(rows, out, info)
    return ExperimentResult(rows, out, files, info)
