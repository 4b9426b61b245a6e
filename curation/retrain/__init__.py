"""Retraining and evaluation (SPEC §9): metrics, the reference predictor, its constant-velocity
floor, and the ``retrain`` stage that runs when the labels of a manifest land."""

from __future__ import annotations

from curation.retrain.baseline import constant_velocity, rollout
from curation.retrain.data import (
    DEFAULT_TEST_SHARE,
    StateArrays,
    arrays_from_table,
    is_test_log,
    load_states,
    log_hash_unit,
    test_split_mask,
)
from curation.retrain.metrics import KS, METRIC_NAMES, MISS_THRESHOLD_M, compute_metrics, per_agent, rank_modes
from curation.retrain.model import ModelConfig, MultiModalMLP, Normalisation, ReferencePredictor, features
from curation.retrain.stage import RetrainError, RetrainSummary, command_argv, read_predictions, run_retrain
from curation.retrain.table import METRICS, read_metrics, write_metrics
from curation.retrain.training import TrainConfig, train_reference

__all__ = [
    "DEFAULT_TEST_SHARE", "KS", "METRICS", "METRIC_NAMES", "MISS_THRESHOLD_M", "ModelConfig", "MultiModalMLP",
    "Normalisation", "ReferencePredictor", "RetrainError", "RetrainSummary", "StateArrays", "TrainConfig",
    "arrays_from_table", "command_argv", "compute_metrics", "constant_velocity", "features", "is_test_log",
    "load_states", "log_hash_unit", "per_agent", "rank_modes", "read_metrics", "read_predictions", "rollout",
    "run_retrain", "test_split_mask", "train_reference", "write_metrics",
]
