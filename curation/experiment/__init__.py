"""The paper's experiment (SPEC §10): oracle-annotated selection rounds, retraining from scratch at
every pool size, compared with random selection; plus two novelty schedules that pick α per round
(from the pool size, or from the gain measured on a validation split)."""

from __future__ import annotations

from curation.experiment.common import SCHEDULE_SHARE, SCHEDULE_VAL, ci95, se
from curation.experiment.context import ExperimentContext, run_jobs
from curation.experiment.knn import KnnPredictor
from curation.experiment.report import (
    against_target,
    curve_figure,
    figure,
    markdown,
    paper_table,
    summarise,
    summary_markdown,
    summary_table,
    target_markdown,
    write_outputs,
)
from curation.experiment.run import (
    ALPHAS,
    BETAS,
    DEFAULT_SEEDS,
    EXPERIMENT_TRAIN,
    MODELS,
    POOL_SHARES,
    QUICK_SEEDS,
    SPLITS,
    ExperimentResult,
    Job,
    Splits,
    experiment_splits,
    fit_model,
    run_experiment,
    run_job,
    scheduled_alpha,
    split_masks,
)

__all__ = ["ALPHAS", "BETAS", "DEFAULT_SEEDS", "EXPERIMENT_TRAIN", "MODELS", "POOL_SHARES", "QUICK_SEEDS",
           "SCHEDULE_SHARE", "SCHEDULE_VAL", "SPLITS", "ExperimentContext", "ExperimentResult", "Job", "KnnPredictor",
           "Splits", "against_target", "ci95", "curve_figure", "experiment_splits", "figure", "fit_model", "markdown",
           "paper_table", "run_experiment", "run_job", "run_jobs", "scheduled_alpha", "se", "split_masks", "summarise",
           "summary_markdown", "summary_table", "target_markdown", "write_outputs"]
