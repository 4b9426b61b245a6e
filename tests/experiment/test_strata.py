"""The per-stratum breakdown of the experiment: strata by cluster frequency, and a small run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from curation.experiment.strata import STRATA, frequency_strata, run_strata, strata_markdown, summarise_strata
from curation.retrain import ModelConfig, TrainConfig
from tests.retrain.conftest import retrain_lake, retrain_lake_src  # noqa: F401  (fixtures)


def test_frequency_strata_by_training_states_in_the_cluster() -> None:
    train = np.array([7] * 150 + [3] * 12 + [5] * 2)
    test = np.array([7, 3, 5, 9, 3])
    names = [STRATA[i][0] for i in frequency_strata(test, train)]
    assert names == ["common", "mid", "rare", "unseen", "mid"]
    assert [STRATA[i][0] for i in frequency_strata(np.array([1]), np.array([], np.int64))] == ["unseen"]


def test_run_strata_small(retrain_lake: Path) -> None:  # noqa: F811
    tcfg = TrainConfig(epochs=1, min_steps=30, batch_size=128, model=ModelConfig(hidden=16, layers=1))
    rows = run_strata(retrain_lake, seeds=(0, 1), alphas=(0.0, 1.0), beta=0.4, pool_shares=(0.2, 0.4),
                      train_config=tcfg)
    # (random + 2 α) × 2 seeds × 2 pools × every stratum
    assert len(rows) == 3 * 2 * 2 * len(STRATA)
    for r in rows:
        same = [x for x in rows if (x["policy"], x["alpha"], x["seed"], x["round"])
                == (r["policy"], r["alpha"], r["seed"], r["round"])]
        n = sum(x["n"] for x in same)
        # the strata partition the test split: their weighted mean is the overall mean
        total = sum(x["n"] * x["minADE_5"] for x in same if x["n"])
        assert total / n == pytest.approx(r["overall"], rel=1e-9)
        if r["stratum"] == "unseen" and r["n"]:
            assert r["covered"] == 0.0  # no training state has their cluster, so no pool can
    summ = summarise_strata(rows)
    assert len(summ) == 2 * len(STRATA)
    assert sum(s["test_share"] for s in summ if s["pool_share"] == 0.2) == pytest.approx(1.0)
    for s in summ:
        if s["n"]:
            overall_diff = sum(x["active"][1.0]["contribution"] for x in summ if x["pool_share"] == s["pool_share"])
            act = {r["seed"]: r["overall"] for r in rows if r["policy"] == "active" and r["alpha"] == 1.0
                   and r["pool_share"] == s["pool_share"] and r["stratum"] == "common"}
            rnd = {r["seed"]: r["overall"] for r in rows if r["policy"] == "random"
                   and r["pool_share"] == s["pool_share"] and r["stratum"] == "common"}
            assert overall_diff == pytest.approx(np.mean([act[k] - rnd[k] for k in rnd]), abs=1e-9)
    table = strata_markdown(rows)
    assert "| 20% | common (100+)" in table and "α=1 − random" in table
