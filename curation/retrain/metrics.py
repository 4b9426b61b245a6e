"""nuScenes-prediction metrics (SPEC §9), vectorised over agents.

Shapes: ``pred`` (n, M, T, 2) metres, ``prob`` (n, M) (only used to rank the modes), ``gt``
(n, T, 2). Modes are ranked by descending probability (ties: lower mode index first, a stable
sort); the top-k are the k most probable (all M when M < k).

Miss: a mode misses when its maximum pointwise L2 error is **strictly greater** than 2 m
(SPEC §9 "above 2 m", PGP's metric; the nuScenes devkit code uses ≥, its README says "greater
than"). An agent misses at k when every one of its top-k modes misses.
"""

from __future__ import annotations

import numpy as np

KS: tuple[int, ...] = (1, 5, 10)
MISS_THRESHOLD_M = 2.0

#: every metric name this module produces, in report order
METRIC_NAMES: tuple[str, ...] = tuple(
    [f"minADE_{k}" for k in KS] + [f"minFDE_{k}" for k in KS] + [f"MissRate_2_{k}" for k in KS]
)


def _check(pred: np.ndarray, prob: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pred = np.asarray(pred, np.float64)
    prob = np.asarray(prob, np.float64)
    gt = np.asarray(gt, np.float64)
    if pred.ndim != 4 or pred.shape[-1] != 2:
        raise ValueError(f"pred must have shape (n, M, T, 2), got {pred.shape}")
    n, m, t, _ = pred.shape
    if prob.shape != (n, m):
        raise ValueError(f"prob must have shape ({n}, {m}) to match pred {pred.shape}, got {prob.shape}")
    if gt.shape != (n, t, 2):
        raise ValueError(f"gt must have shape ({n}, {t}, 2) to match pred {pred.shape}, got {gt.shape}")
    if m == 0:
        raise ValueError("pred has no modes (M = 0)")
    return pred, prob, gt


def rank_modes(prob: np.ndarray) -> np.ndarray:
    """(n, M) int64 mode indices by descending probability (stable: ties keep the lower index)."""
    return np.argsort(-np.asarray(prob, np.float64), axis=1, kind="stable")


def mode_errors(pred: np.ndarray, prob: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-agent, per-ranked-mode errors: (ade, fde, max_err), each (n, M), column 0 = most probable."""
    pred, prob, gt = _check(pred, prob, gt)
    order = rank_modes(prob)
    ranked = np.take_along_axis(pred, order[:, :, None, None], axis=1)
    dist = np.linalg.norm(ranked - gt[:, None], axis=-1)  # (n, M, T)
    return dist.mean(axis=-1), dist[..., -1], dist.max(axis=-1)


def per_agent(pred: np.ndarray, prob: np.ndarray, gt: np.ndarray, ks: tuple[int, ...] = KS) -> dict[str, np.ndarray]:
    """Every metric per agent: name → (n,) float64 (miss rates as 0.0 / 1.0)."""
    ade, fde, mx = mode_errors(pred, prob, gt)
    out: dict[str, np.ndarray] = {}
    for k in ks:
        kk = min(int(k), ade.shape[1])
        out[f"minADE_{k}"] = ade[:, :kk].min(axis=1)
    for k in ks:
        kk = min(int(k), ade.shape[1])
        out[f"minFDE_{k}"] = fde[:, :kk].min(axis=1)
    for k in ks:
        kk = min(int(k), ade.shape[1])
        out[f"MissRate_2_{k}"] = (mx[:, :kk] > MISS_THRESHOLD_M).all(axis=1).astype(np.float64)
    return out


def compute_metrics(pred: np.ndarray, prob: np.ndarray, gt: np.ndarray, ks: tuple[int, ...] = KS) -> dict[str, float]:
    """Means over agents of minADE_k, minFDE_k and MissRate_2_k for k in ``ks``."""
    pa_ = per_agent(pred, prob, gt, ks)
    if next(iter(pa_.values())).size == 0:
        raise ValueError("no agents to evaluate (n = 0)")
    return {name: float(v.mean()) for name, v in pa_.items()}
