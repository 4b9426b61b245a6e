"""Constant-velocity-and-yaw-rate floor (the nuScenes devkit's physics baselines, SPEC §9).

Rolls the current speed ``v`` (m/s) and heading change rate ``h`` (rad/s) forward on the 12-step,
0.5-s grid in the vehicle frame (x forward, y left, positive ``h`` turns left). With ``modes`` > 1
the yaw rate is perturbed symmetrically (``h + k·yaw_rate_step``) and the unperturbed mode is the
most probable.
"""

from __future__ import annotations

import numpy as np

HORIZON_STEPS = 12
STEP_S = 0.5
TIMES_S = STEP_S * np.arange(1, HORIZON_STEPS + 1, dtype=np.float64)  # (12,) +0.5 … +6 s


def rollout(v: np.ndarray, h: np.ndarray, times_s: np.ndarray = TIMES_S) -> np.ndarray:
    """(n, T, 2) positions of a unicycle at constant speed v (n,) and yaw rate h (n,), from the origin
    heading +x: x = v/h·sin(h t), y = v/h·(1 − cos(h t)) (the straight line as h → 0)."""
    v = np.nan_to_num(np.asarray(v, np.float64))[:, None]
    h = np.nan_to_num(np.asarray(h, np.float64))[:, None]
    t = np.asarray(times_s, np.float64)[None, :]
    ht = h * t
    small = np.abs(h) < 1e-6
    safe_h = np.where(small, 1.0, h)
    x = np.where(small, v * t * (1 - ht**2 / 6), v * np.sin(ht) / safe_h)
    y = np.where(small, v * t * ht / 2, v * (1 - np.cos(ht)) / safe_h)
    return np.stack([x, y], axis=-1)


def constant_velocity(
    v: np.ndarray, h: np.ndarray, modes: int = 1, yaw_rate_step: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """pred (n, modes, 12, 2) and prob (n, modes) of the constant-velocity-and-yaw-rate baseline.

    modes must be odd; mode k uses yaw rate h + (k − modes//2)·yaw_rate_step (rad/s) and probability
    decreasing with |k − modes//2|.
    """
    if modes < 1 or modes % 2 == 0:
        raise ValueError(f"modes must be a positive odd number, got {modes}")
    v = np.asarray(v, np.float64)
    h = np.asarray(h, np.float64)
    offsets = (np.arange(modes) - modes // 2) * yaw_rate_step
    pred = np.stack([rollout(v, h + d) for d in offsets], axis=1)
    w = 1.0 / (1.0 + np.abs(offsets))
    prob = np.broadcast_to(w / w.sum(), (v.shape[0], modes)).copy()
    return pred, prob
