"""A 10-nearest-neighbour multimodal predictor: the optional second model of the experiment.

Deliberately simple and data-hungry: it has no parameters to fit beyond the standardisation, so
its error depends only on which states are in the pool — a direct read-out of coverage. Inputs are
the reference predictor's 12 features (:func:`curation.retrain.model.features`), standardised with
the pool's mean / std; the k nearest pool states in that space (L2, ``scipy.spatial.cKDTree``) give
the k modes: each neighbour's future as a residual over its own constant-velocity-and-yaw-rate
rollout, added to the query's rollout. Mode probability decreases with the neighbour distance.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from curation.retrain.baseline import rollout
from curation.retrain.model import features


class KnnPredictor:
    """``fit`` on a pool (past (n, 4, 2), v, a, h (n,), fut (n, 12, 2)); ``predict`` like
    :meth:`curation.retrain.model.ReferencePredictor.predict`: pred (m, k, 12, 2), prob (m, k)."""

    def __init__(self, k: int = 10) -> None:
        if k < 1:
            raise ValueError(f"k must be ≥ 1, got {k}")
        self.k = k

    def fit(self, past: np.ndarray, v: np.ndarray, a: np.ndarray, h: np.ndarray, fut: np.ndarray) -> KnnPredictor:
        x = features(past, v, a, h)
        if x.shape[0] == 0:
            raise ValueError("no training states")
        self.mean = x.mean(axis=0)
        std = x.std(axis=0)
        self.std = np.where(std > 1e-6, std, 1.0)
        self.tree = cKDTree((x - self.mean) / self.std)
        self.residual = np.asarray(fut, np.float64) - rollout(v, h)
        return self

    def predict(self, past: np.ndarray, v: np.ndarray, a: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = (features(past, v, a, h) - self.mean) / self.std
        k = min(self.k, self.residual.shape[0])
        d, idx = self.tree.query(q, k=k)
        d, idx = d.reshape(q.shape[0], k), idx.reshape(q.shape[0], k)
        pred = rollout(v, h)[:, None] + self.residual[idx]
        w = 1.0 / (d + 1e-6)
        return pred, w / w.sum(axis=1, keepdims=True)
