"""Training of the reference predictor: winner-takes-all regression + mode classification.

Loss per state (PGP / MTP): the best mode is the one with the lowest ADE to the ground truth
(argmin, no gradient); loss = smooth-L1 between that mode and the ground truth (in the stored
residual scale) + cross-entropy of the mode logits against the best mode's index.

Deterministic for a seed: ``torch.manual_seed``, ``torch.use_deterministic_algorithms(True)``, a
fixed intra-op thread count (1 by default; restored afterwards), batches drawn by
``numpy.random.default_rng(seed)``. AdamW with a cosine learning-rate decay over all steps.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from curation.retrain.baseline import rollout
from curation.retrain.model import ModelConfig, MultiModalMLP, Normalisation, ReferencePredictor, features

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings. ``min_steps``: small pools get more epochs so that every model sees at
    least this many gradient steps (pools of 500 and 15,000 states are then trained comparably)."""

    epochs: int = 30
    min_steps: int = 1500
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-4
    cls_weight: float = 0.5
    seed: int = 0
    threads: int = 1
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer ≥ 1, got {v!r}")
        if not isinstance(self.min_steps, int) or self.min_steps < 0:
            raise ValueError(f"min_steps must be an integer ≥ 0, got {self.min_steps!r}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"lr must be > 0, got {self.lr!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@contextmanager
def deterministic(seed: int, threads: int) -> Iterator[None]:
    """Seed torch, force deterministic kernels and a fixed thread count; restore them on exit."""
    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(old_det)
        torch.set_num_threads(old_threads)


def wta_loss(traj: torch.Tensor, logit: torch.Tensor, target: torch.Tensor, scale: torch.Tensor,
             cls_weight: float) -> torch.Tensor:
    """traj (B, M, T, 2) and target (B, T, 2) residuals in scaled units; scale (T, 2) metres per unit."""
    with torch.no_grad():
        err_m = torch.linalg.vector_norm((traj - target[:, None]) * scale, dim=-1).mean(dim=-1)  # (B, M)
        best = err_m.argmin(dim=1)
    chosen = traj[torch.arange(traj.shape[0]), best]
    reg = F.smooth_l1_loss(chosen, target)
    return reg + cls_weight * F.cross_entropy(logit, best)


def train_reference(
    past: np.ndarray, v: np.ndarray, a: np.ndarray, h: np.ndarray, fut: np.ndarray,
    config: TrainConfig | None = None, progress: Callable[[int, int, str], None] | None = None,
) -> ReferencePredictor:
    """Train a :class:`ReferencePredictor` on n states: past (n, 4, 2), v, a, h (n,), fut (n, 12, 2)."""
    cfg = config or TrainConfig()
    n = int(np.asarray(v).shape[0])
    if n == 0:
        raise ValueError("no training states")
    t0 = time.perf_counter()
    x_raw = features(past, v, a, h)
    residual = np.asarray(fut, np.float64) - rollout(v, h)
    norm = Normalisation.fit(x_raw, residual)
    x = torch.as_tensor((x_raw - norm.x_mean) / norm.x_std, dtype=torch.float32)
    y = torch.as_tensor(residual / norm.y_scale, dtype=torch.float32)
    scale = torch.as_tensor(norm.y_scale, dtype=torch.float32)
    bs = min(cfg.batch_size, n)
    per_epoch = math.ceil(n / bs)
    epochs = max(cfg.epochs, math.ceil(cfg.min_steps / per_epoch))
    total = epochs * per_epoch
    rng = np.random.default_rng(cfg.seed)
    with deterministic(cfg.seed, cfg.threads):
        net = MultiModalMLP(cfg.model)
        opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, total) / total)))
        net.train()
        last = float("nan")
        for ep in range(epochs):
            perm = torch.as_tensor(rng.permutation(n))
            for s in range(0, n, bs):
                idx = perm[s:s + bs]
                traj, logit = net(x[idx])
                loss = wta_loss(traj, logit, y[idx], scale, cfg.cls_weight)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
                last = float(loss.detach())
            if progress is not None:
                progress(ep + 1, epochs, "train")
        net.eval()
    secs = time.perf_counter() - t0
    log.info("trained reference predictor on %d states: %d epochs, %d steps, %.1f s, last loss %.4f",
             n, epochs, total, secs, last)
    meta = {"train_states": n, "epochs": epochs, "steps": total, "train_seconds": round(secs, 3),
            "final_loss": last, "train_config": cfg.to_dict()}
    return ReferencePredictor(net, norm, meta)
