"""The reference multimodal predictor (SPEC §9): an MLP over ego-motion inputs, 10 modes + logits.

Inputs (what the vehicle logged, nothing an annotator labels): the 4 past positions (−2 … −0.5 s,
vehicle frame), the current ``v``, ``a``, ``h`` and the curvature of the last second derived from
the past positions — 12 numbers, standardised with the training mean / std stored in the model.
Output: ``modes`` future paths of 12 × [forward, left] metres, predicted as a residual over the
constant-velocity-and-yaw-rate rollout (scaled by a stored per-coordinate std), and one logit per
mode (softmax = mode probability).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from curation.retrain.baseline import rollout

N_FEATURES = 12
FEATURE_NAMES = (
    "past_x_-2.0", "past_y_-2.0", "past_x_-1.5", "past_y_-1.5", "past_x_-1.0", "past_y_-1.0",
    "past_x_-0.5", "past_y_-0.5", "v", "a", "h", "curvature_last_1s",
)
MODEL_FILE = "model.pt"
CONFIG_FILE = "model.json"


def curvature_last_second(past: np.ndarray) -> np.ndarray:
    """(n,) 1/m: heading change between the chords −1 → −0.5 s and −0.5 → 0 s over their mean length
    (exact on a circle at constant speed; 0 when the vehicle moved less than 0.5 m)."""
    past = np.asarray(past, np.float64)
    p1, p2 = past[:, 2], past[:, 3]
    d1 = p2 - p1
    d2 = -p2  # the current position is the origin
    ang = np.arctan2(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0], (d1 * d2).sum(axis=1))
    length = np.linalg.norm(d1, axis=1) + np.linalg.norm(d2, axis=1)
    return np.where(length > 0.5, 2.0 * ang / np.maximum(length, 0.5), 0.0)


def features(past: np.ndarray, v: np.ndarray, a: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(n, 12) float64 raw inputs: past (n, 4, 2), v, a, h (n,)."""
    past = np.asarray(past, np.float64)
    n = past.shape[0]
    if past.shape[1:] != (4, 2):
        raise ValueError(f"past must have shape (n, 4, 2), got {past.shape}")
    cols = [past.reshape(n, 8), np.asarray(v, np.float64)[:, None], np.asarray(a, np.float64)[:, None],
            np.asarray(h, np.float64)[:, None], curvature_last_second(past)[:, None]]
    return np.nan_to_num(np.concatenate(cols, axis=1), nan=0.0, posinf=0.0, neginf=0.0)


@dataclass(frozen=True)
class ModelConfig:
    """Architecture: ``layers`` hidden layers of ``hidden`` units (ReLU), ``modes`` output modes."""

    modes: int = 10
    hidden: int = 256
    layers: int = 3
    horizon_steps: int = 12

    def __post_init__(self) -> None:
        for name in ("modes", "hidden", "layers", "horizon_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer ≥ 1, got {v!r}")


class MultiModalMLP(nn.Module):
    """(B, 12) standardised features → (B, M, T, 2) scaled residuals and (B, M) logits."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        dims = [N_FEATURES] + [cfg.hidden] * cfg.layers
        body: list[nn.Module] = []
        for i, o in zip(dims[:-1], dims[1:], strict=True):
            body += [nn.Linear(i, o), nn.ReLU()]
        self.body = nn.Sequential(*body)
        self.traj = nn.Linear(cfg.hidden, cfg.modes * cfg.horizon_steps * 2)
        self.logit = nn.Linear(cfg.hidden, cfg.modes)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.body(x)
        b = x.shape[0]
        return self.traj(z).view(b, self.cfg.modes, self.cfg.horizon_steps, 2), self.logit(z)


@dataclass
class Normalisation:
    """Input mean / std (12,) and output residual scale (T, 2), fitted on the training states."""

    x_mean: np.ndarray
    x_std: np.ndarray
    y_scale: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {"x_mean": self.x_mean.tolist(), "x_std": self.x_std.tolist(), "y_scale": self.y_scale.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normalisation:
        return cls(np.asarray(d["x_mean"], np.float64), np.asarray(d["x_std"], np.float64),
                   np.asarray(d["y_scale"], np.float64))

    @classmethod
    def fit(cls, x: np.ndarray, residual: np.ndarray) -> Normalisation:
        std = x.std(axis=0)
        ys = np.sqrt((residual**2).mean(axis=0))
        return cls(x.mean(axis=0), np.where(std > 1e-6, std, 1.0), np.where(ys > 1e-3, ys, 1e-3))


class ReferencePredictor:
    """A trained :class:`MultiModalMLP` with its normalisation; ``predict`` works in metres."""

    def __init__(self, net: MultiModalMLP, norm: Normalisation, meta: dict[str, Any] | None = None) -> None:
        self.net = net.eval()
        self.norm = norm
        self.meta = dict(meta or {})

    @property
    def config(self) -> ModelConfig:
        return self.net.cfg

    def standardise(self, x_raw: np.ndarray) -> np.ndarray:
        return (x_raw - self.norm.x_mean) / self.norm.x_std

    @torch.no_grad()
    def predict(self, past: np.ndarray, v: np.ndarray, a: np.ndarray, h: np.ndarray,
                batch: int = 8192) -> tuple[np.ndarray, np.ndarray]:
        """pred (n, M, 12, 2) metres and prob (n, M) for n states."""
        x = self.standardise(features(past, v, a, h))
        base = rollout(v, h)
        outs, probs = [], []
        for s in range(0, x.shape[0], batch):
            traj, logit = self.net(torch.as_tensor(x[s:s + batch], dtype=torch.float32))
            outs.append(traj.double().numpy())
            probs.append(torch.softmax(logit.double(), dim=1).numpy())
        m, t = self.config.modes, self.config.horizon_steps
        res = np.concatenate(outs) if outs else np.zeros((0, m, t, 2))
        prob = np.concatenate(probs) if probs else np.zeros((0, m))
        return base[:, None] + res * self.norm.y_scale, prob

    def save(self, folder: str | Path) -> Path:
        """Write ``model.pt`` (state dict) and ``model.json`` (config, normalisation, meta) to ``folder``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        torch.save(self.net.state_dict(), folder / MODEL_FILE)
        doc = {"model": "reference", "config": asdict(self.config), "normalisation": self.norm.to_dict(),
               "features": list(FEATURE_NAMES), "meta": self.meta}
        (folder / CONFIG_FILE).write_text(json.dumps(doc, indent=2, sort_keys=True, default=str) + "\n")
        return folder / MODEL_FILE

    @classmethod
    def load(cls, folder: str | Path) -> ReferencePredictor:
        folder = Path(folder)
        doc = json.loads((folder / CONFIG_FILE).read_text())
        net = MultiModalMLP(ModelConfig(**doc["config"]))
        net.load_state_dict(torch.load(folder / MODEL_FILE, weights_only=True))
        return cls(net, Normalisation.from_dict(doc["normalisation"]), doc.get("meta"))
