"""The --quick experiment on a small clustered lake: shape and sanity of the outputs."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from curation.experiment import markdown, run_experiment, scheduled_alpha, summarise
from tests.retrain.conftest import retrain_lake, retrain_lake_src  # noqa: F401  (fixtures)


@pytest.mark.parametrize(("share", "alpha"), [pytest.param(0.1, 0.2, id="10%"), pytest.param(0.3, 0.6, id="30%"),
                                              pytest.param(0.5, 1.0, id="50%"), pytest.param(0.9, 1.0, id="capped")])
def test_schedule(share: float, alpha: float) -> None:
    assert scheduled_alpha(share) == pytest.approx(alpha)


def test_quick_experiment(retrain_lake: Path, tmp_path: Path) -> None:  # noqa: F811
    r = run_experiment(retrain_lake, quick=True, out_dir=tmp_path / "out")
    # quick: 3 α × 2 β active + random + schedule, 2 pool sizes, 1 seed
    assert len(r.rows) == (3 * 2 + 2) * 2
    sizes = r.info["pool_sizes"]
    assert sizes == [round(0.1 * r.info["train_states"]), round(0.2 * r.info["train_states"])]
    for row in r.rows:
        assert row["pool_size"] == sizes[row["round"] - 1]
        assert 0 < row["minADE_10"] <= row["minADE_5"] <= row["minADE_1"]
        assert row["minADE_5"] < r.info["constant_velocity"]["minADE_5"]  # even a tiny model beats the floor
        if row["policy"] == "active":
            assert row["novel_picks"] + row["familiar_picks"] + row["random_fill_picks"] > 0
    a0 = [x for x in r.rows if x["policy"] == "active" and x["alpha"] == 0.0 and x["round"] == 2]
    assert all(x["novel_picks"] == 0 for x in a0)
    with open(r.files["csv"]) as f:
        assert len(list(csv.DictReader(f))) == len(r.rows)
    for k in ("table", "figure", "summary"):
        assert Path(r.files[k]).stat().st_size > 0
    table = Path(r.files["table"]).read_text()
    assert "| 10% |" in table and "| 20% |" in table and "schedule" in table
    summ = summarise(r.rows)
    assert [s["pool_share"] for s in summ] == [0.1, 0.2]
    for s in summ:
        active = [x["minADE_5"] for x in r.rows if x["policy"] == "active" and x["pool_share"] == s["pool_share"]]
        assert s["best"] == pytest.approx(min(active))
        assert s["best_diff"] == pytest.approx(s["best"] - s["random"])


def test_summary_standard_error_and_paired_difference() -> None:
    rows = []
    for seed, (rnd, act) in enumerate([(2.0, 1.5), (2.2, 1.9), (2.4, 2.0)]):
        base = {"seed": seed, "pool_share": 0.1, "pool_size": 10, "minADE_10": 1.0}
        rows.append({**base, "policy": "random", "alpha": None, "beta": None, "minADE_5": rnd})
        rows.append({**base, "policy": "active", "alpha": 0.4, "beta": 0.2, "minADE_5": act})
    s = summarise(rows)[0]
    d = np.array([-0.5, -0.3, -0.4])
    assert s["best_diff"] == pytest.approx(d.mean())
    assert s["best_diff_se"] == pytest.approx(d.std(ddof=1) / np.sqrt(3))
    assert s["random_se"] == pytest.approx(np.std([2.0, 2.2, 2.4], ddof=1) / np.sqrt(3))
    assert (s["best_alpha"], s["best_beta"]) == (0.4, 0.2)
    assert "-0.400 ± 0.058" in markdown(rows)
