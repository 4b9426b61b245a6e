"""The user's own model in the experiment: ``curation experiment --command "… {train_manifest}
{test_manifest} {output_dir}"`` runs the command once per pool (and per candidate of the validation
schedule), exactly as ``curation retrain --command`` does (:func:`curation.retrain.stage.run_command`:
the same manifests, the same ``predictions.parquet`` contract), and scores what it predicted.

The command is handed every test and validation state at once (without their futures), so that one
training run answers both the test metrics and the validation schedule."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from curation.retrain.data import StateArrays
from curation.retrain.stage import run_command


def concat_states(parts: list[StateArrays]) -> StateArrays:
    """The states of ``parts`` one after the other."""
    fields = list(StateArrays.__dataclass_fields__)
    return StateArrays(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))


class CommandPredictions:
    """The predictions of one run of the user's command, looked up by ``state_id``."""

    def __init__(self, state_ids: np.ndarray, pred: np.ndarray, prob: np.ndarray) -> None:
        order = np.argsort(state_ids, kind="stable")
        self.ids = np.asarray(state_ids, dtype=object)[order]
        self.pred, self.prob = pred[order], prob[order]

    def predict_states(self, s: StateArrays) -> tuple[np.ndarray, np.ndarray]:
        """pred (n, M, 12, 2), prob (n, M) of the states ``s`` (each must have been predicted)."""
        pos = np.searchsorted(self.ids, s.state_id)
        pos = np.minimum(pos, len(self.ids) - 1)
        bad = self.ids[pos] != s.state_id
        if bad.any():
            raise ValueError(f"{int(bad.sum())} states were not handed to the training command "
                             f"(e.g. {s.state_id[bad][0]})")
        return self.pred[pos], self.prob[pos]


def fit_command(command: str, pool: StateArrays, scored: StateArrays, work_dir: Path) -> CommandPredictions:
    """Run ``command`` with ``pool`` as its training manifest and ``scored`` as its test manifest in
    ``work_dir``; raises :class:`curation.retrain.RetrainError` when it fails or its predictions do
    not cover ``scored``."""
    pred, prob = run_command(command, pool, scored, work_dir)
    return CommandPredictions(scored.state_id, pred, prob)
