"""SPEC §9 metrics on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from curation.retrain.metrics import METRIC_NAMES, compute_metrics, per_agent

T = 12


def path(dx: float = 0.0, dy: float = 0.0, last_dy: float | None = None) -> np.ndarray:
    """(12, 2): ground truth x = 1..12, shifted by (dx, dy); ``last_dy`` overrides the last point's y shift."""
    p = np.stack([np.arange(1, T + 1, dtype=float), np.zeros(T)], axis=1) + [dx, dy]
    if last_dy is not None:
        p[-1, 1] = last_dy
    return p


GT = path()


@pytest.mark.parametrize(
    ("modes", "probs", "expected"),
    [
        pytest.param([path(dy=1.0)], [1.0],
                     {"minADE_1": 1.0, "minADE_5": 1.0, "minADE_10": 1.0, "minFDE_1": 1.0, "MissRate_2_1": 0.0},
                     id="one-mode-offset-1m"),
        pytest.param([path(dy=3.0), path(dy=0.5)], [0.9, 0.1],
                     {"minADE_1": 3.0, "minADE_5": 0.5, "minFDE_1": 3.0, "minFDE_5": 0.5,
                      "MissRate_2_1": 1.0, "MissRate_2_5": 0.0}, id="better-mode-ranked-second"),
        pytest.param([path(dy=0.5)] + [path(dy=4.0)] * 5 + [path(dy=0.1)], [0.01] + [0.1] * 5 + [0.2],
                     {"minADE_1": 0.1, "minADE_5": 0.1, "minADE_10": 0.1}, id="most-probable-is-last-index"),
        pytest.param([path(dy=4.0)] * 5 + [path(dy=0.25)], [0.2] * 5 + [0.0],
                     {"minADE_5": 4.0, "minADE_10": 0.25, "MissRate_2_5": 1.0, "MissRate_2_10": 0.0},
                     id="sixth-mode-only-in-top10"),
        pytest.param([path(last_dy=6.0)], [1.0],
                     {"minADE_1": 0.5, "minFDE_1": 6.0, "MissRate_2_1": 1.0}, id="only-endpoint-off"),
        pytest.param([path(dy=2.0)], [1.0], {"MissRate_2_1": 0.0, "minADE_1": 2.0}, id="exactly-2m-is-not-a-miss"),
        pytest.param([path(dy=2.0 + 1e-9)], [1.0], {"MissRate_2_1": 1.0}, id="just-above-2m-is-a-miss"),
        pytest.param([path(dx=3.0, dy=4.0)], [1.0], {"minADE_1": 5.0, "minFDE_10": 5.0}, id="l2-not-l1"),
    ],
)
def test_single_agent(modes: list[np.ndarray], probs: list[float], expected: dict[str, float]) -> None:
    pred = np.asarray(modes)[None]
    got = compute_metrics(pred, np.asarray(probs)[None], GT[None])
    for k, v in expected.items():
        assert got[k] == pytest.approx(v, abs=1e-12), k


def test_mean_over_agents() -> None:
    pred = np.stack([np.asarray([path(dy=1.0), path(dy=3.0)]), np.asarray([path(dy=5.0), path(dy=3.0)])])
    prob = np.array([[0.6, 0.4], [0.6, 0.4]])
    got = compute_metrics(pred, prob, np.stack([GT, GT]))
    assert got["minADE_1"] == pytest.approx((1.0 + 5.0) / 2)
    assert got["minADE_5"] == pytest.approx((1.0 + 3.0) / 2)
    assert got["MissRate_2_1"] == pytest.approx(0.5)
    assert got["MissRate_2_5"] == pytest.approx(0.5)
    assert set(got) == set(METRIC_NAMES)


def test_per_agent_shapes_and_monotone_in_k() -> None:
    rng = np.random.default_rng(0)
    pred = rng.normal(size=(50, 12, T, 2)) * 3
    prob = rng.random((50, 12))
    gt = rng.normal(size=(50, T, 2))
    m = per_agent(pred, prob, gt)
    assert all(v.shape == (50,) for v in m.values())
    assert (m["minADE_1"] >= m["minADE_5"]).all() and (m["minADE_5"] >= m["minADE_10"]).all()
    assert (m["MissRate_2_1"] >= m["MissRate_2_10"]).all()


@pytest.mark.parametrize(
    ("pred_shape", "prob_shape", "gt_shape"),
    [
        pytest.param((2, 3, T, 2), (2, 4), (2, T, 2), id="prob-modes-mismatch"),
        pytest.param((2, 3, T, 2), (2, 3), (3, T, 2), id="gt-agents-mismatch"),
        pytest.param((2, 3, T), (2, 3), (2, T, 2), id="pred-not-4d"),
        pytest.param((2, 3, T, 2), (2, 3), (2, T - 1, 2), id="horizon-mismatch"),
    ],
)
def test_bad_shapes(pred_shape: tuple[int, ...], prob_shape: tuple[int, ...], gt_shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="shape"):
        compute_metrics(np.zeros(pred_shape), np.zeros(prob_shape), np.zeros(gt_shape))
