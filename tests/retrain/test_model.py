"""Baseline, split and reference predictor."""

from __future__ import annotations

import numpy as np
import pytest

from curation.lake import Lake
from curation.retrain import (
    ReferencePredictor,
    TrainConfig,
    compute_metrics,
    constant_velocity,
    is_test_log,
    load_states,
    log_hash_unit,
    rollout,
    test_split_mask,
    train_reference,
)
from curation.retrain.model import ModelConfig, curvature_last_second

SMALL = TrainConfig(epochs=1, min_steps=150, batch_size=256, model=ModelConfig(hidden=64, layers=2))


@pytest.mark.parametrize(
    ("v", "h", "t", "expected"),
    [
        pytest.param(10.0, 0.0, 6.0, (60.0, 0.0), id="straight-60m"),
        pytest.param(0.0, 0.3, 6.0, (0.0, 0.0), id="stopped"),
        pytest.param(np.pi / 3, np.pi / 6, 6.0, (0.0, 4.0), id="half-circle-left-r2"),
        pytest.param(np.pi / 3, -np.pi / 6, 3.0, (2.0, -2.0), id="quarter-circle-right-r2"),
    ],
)
def test_rollout_closed_form(v: float, h: float, t: float, expected: tuple[float, float]) -> None:
    got = rollout(np.array([v]), np.array([h]), np.array([t]))[0, 0]
    assert got == pytest.approx(expected, abs=1e-9)


def test_constant_velocity_modes() -> None:
    pred, prob = constant_velocity(np.array([5.0, 8.0]), np.array([0.0, 0.1]), modes=5)
    assert pred.shape == (2, 5, 12, 2) and prob.shape == (2, 5)
    assert np.argmax(prob[0]) == 2 and prob[0].sum() == pytest.approx(1.0)
    assert np.allclose(pred[:, 2], rollout(np.array([5.0, 8.0]), np.array([0.0, 0.1])))
    with pytest.raises(ValueError, match="odd"):
        constant_velocity(np.zeros(1), np.zeros(1), modes=4)


def test_curvature_of_a_circle() -> None:
    r = 20.0
    ang = np.array([-4, -3, -2, -1]) * 0.5 * 10.0 / r  # 10 m/s on a left circle of radius 20 m
    past = np.stack([r * np.sin(ang), r * (1 - np.cos(ang))], axis=1)[None]
    assert curvature_last_second(past)[0] == pytest.approx(1 / r, rel=0.02)


def test_split_is_stable_and_by_hash() -> None:
    ids = [f"log-{i:04d}" for i in range(2000)]
    mask = test_split_mask(ids)
    assert mask.tolist() == [is_test_log(s) for s in ids]
    assert 0.17 < mask.mean() < 0.23
    assert test_split_mask(ids, 0.0).sum() == 0
    with pytest.raises(ValueError, match="test_share"):
        is_test_log("x", 1.0)


def test_split_hash_value() -> None:
    import hashlib

    h = hashlib.sha256(b"log-0000").digest()[:8]
    assert log_hash_unit("log-0000") == int.from_bytes(h, "big") / 2**64


def test_training_is_deterministic() -> None:
    rng = np.random.default_rng(0)
    n = 300
    past, v, a, h = rng.normal(size=(n, 4, 2)), rng.random(n) * 10, rng.normal(size=n), rng.normal(size=n) * 0.1
    fut = rollout(v, h) + rng.normal(size=(n, 12, 2))
    cfg = TrainConfig(epochs=1, min_steps=20, batch_size=64, model=ModelConfig(hidden=32, layers=1))
    p1, q1 = train_reference(past, v, a, h, fut, cfg).predict(past, v, a, h)
    p2, q2 = train_reference(past, v, a, h, fut, cfg).predict(past, v, a, h)
    assert np.array_equal(p1, p2) and np.array_equal(q1, q2)
    p3, _ = train_reference(past, v, a, h, fut, TrainConfig(epochs=1, min_steps=20, batch_size=64, seed=1,
                                                             model=cfg.model)).predict(past, v, a, h)
    assert not np.array_equal(p1, p3)


def test_save_load_roundtrip(tmp_path) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(1)
    n = 200
    past, v, a, h = rng.normal(size=(n, 4, 2)), rng.random(n) * 10, rng.normal(size=n), rng.normal(size=n) * 0.1
    fut = rollout(v, h)
    m = train_reference(past, v, a, h, fut, TrainConfig(epochs=1, min_steps=10, model=ModelConfig(hidden=16, layers=1)))
    m.save(tmp_path)
    m2 = ReferencePredictor.load(tmp_path)
    assert np.array_equal(m.predict(past, v, a, h)[0], m2.predict(past, v, a, h)[0])
    assert m2.norm.x_mean.shape == (12,) and m2.norm.y_scale.shape == (12, 2)


def test_model_beats_constant_velocity(retrain_lake) -> None:  # type: ignore[no-untyped-def]
    s = load_states(Lake(retrain_lake))
    test = test_split_mask(s.log_id.tolist())
    assert 0 < test.sum() < len(s)
    tr, te = s.take(np.flatnonzero(~test)), s.take(np.flatnonzero(test))
    model = train_reference(tr.past, tr.v, tr.a, tr.h, tr.fut, SMALL)
    got = compute_metrics(*model.predict(te.past, te.v, te.a, te.h), te.fut)
    cv = compute_metrics(*constant_velocity(te.v, te.h, modes=5), te.fut)
    # measured: ≈ 1.9 m vs 5.2 m with this small config; a factor 1.5 holds with room to spare
    assert got["minADE_5"] * 1.5 < cv["minADE_5"], (got["minADE_5"], cv["minADE_5"])
