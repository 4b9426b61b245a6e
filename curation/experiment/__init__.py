"""The paper's experiment (SPEC §10): oracle-annotated selection rounds, retraining from scratch at
every pool size, compared with random selection; plus two novelty schedules that pick α per round
(from the pool size, or from the gain measured on a validation split)."""

from __future__ import annotations

from curation.experiment.knn import KnnPredictor
from curation.experiment.report import (
    against_target,
    curve_figure,
    figure,
    markdown,
    paper_table,
    summarise,
    target_markdown,
    write_outputs,
)
from curation.experiment.run import (
    ALPHAS,
    BETAS,
    EXPERIMENT_TRAIN,
    MODELS,
    POOL_SHARES,
    SCHEDULE_SHARE,
    SCHEDULE_VAL,
    ExperimentResult,
    Job,
    fit_model,
    run_experiment,
    scheduled_alpha,
    split_masks,
)

__all__ = ["ALPHAS", "BETAS", "EXPERIMENT_TRAIN", "MODELS", "POOL_SHARES", "SCHEDULE_SHARE", "SCHEDULE_VAL",
           "ExperimentResult", "Job", "KnnPredictor", "against_target", "curve_figure", "figure", "fit_model",
           "markdown", "paper_table", "run_experiment", "scheduled_alpha", "split_masks", "summarise",
           "target_markdown", "write_outputs"]
