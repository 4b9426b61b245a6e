"""The paper's experiment (SPEC §10): oracle-annotated selection rounds, retraining from scratch at
every pool size, compared with random selection; plus a novelty schedule that picks α per round."""

from __future__ import annotations

from curation.experiment.report import figure, markdown, summarise, write_outputs
from curation.experiment.run import (
    ALPHAS,
    BETAS,
    POOL_SHARES,
    ExperimentResult,
    Job,
    run_experiment,
    scheduled_alpha,
)

__all__ = ["ALPHAS", "BETAS", "POOL_SHARES", "ExperimentResult", "Job", "figure", "markdown", "run_experiment",
           "scheduled_alpha", "summarise", "write_outputs"]
