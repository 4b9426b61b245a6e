"""The --quick experiment on a small clustered lake: shape and sanity of the outputs; the splits, the
validation schedule, the 10-NN predictor and the target checks on hand-made rows."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from curation.experiment import (
    ExperimentContext,
    Job,
    KnnPredictor,
    against_target,
    markdown,
    run_experiment,
    run_job,
    scheduled_alpha,
    split_masks,
    summarise,
)
from curation.experiment.report import rerender
from curation.lake import Lake
from curation.retrain import ModelConfig, TrainConfig, load_states, test_split_mask
from tests.retrain.conftest import retrain_lake, retrain_lake_src  # noqa: F401  (fixtures)


@pytest.mark.parametrize(("share", "alpha"), [pytest.param(0.1, 0.2, id="10%"), pytest.param(0.3, 0.6, id="30%"),
                                              pytest.param(0.5, 1.0, id="50%"), pytest.param(0.9, 1.0, id="capped")])
def test_schedule(share: float, alpha: float) -> None:
    assert scheduled_alpha(share) == pytest.approx(alpha)


def test_split_masks_disjoint_stable_and_the_spec_test_split() -> None:
    logs = np.array([f"veh{i % 7}-2026-01-{i:04d}" for i in range(2000)], dtype=object)
    test, val = split_masks(logs, 0.2, 0.1)
    assert not (test & val).any()
    np.testing.assert_array_equal(test, test_split_mask(logs.tolist(), 0.2))  # the SPEC §9 split, unchanged
    assert 0.07 < val.mean() < 0.13
    t2, v2 = split_masks(logs[::-1], 0.2, 0.1)  # by log id only, not by position
    np.testing.assert_array_equal(v2, val[::-1])
    np.testing.assert_array_equal(t2, test[::-1])
    assert not split_masks(logs, 0.2, 0.0)[1].any()
    with pytest.raises(ValueError, match="val_share"):
        split_masks(logs, 0.2, 0.8)


def test_quick_experiment(retrain_lake: Path, tmp_path: Path) -> None:  # noqa: F811
    r = run_experiment(retrain_lake, quick=True, out_dir=tmp_path / "out")
    # quick: 3 α × 2 β active + random + two schedules, 2 pool sizes, 2 seeds
    assert len(r.rows) == (3 * 2 + 3) * 2 * 2 and r.info["seeds"] == [0, 1]
    assert r.info["split"]["kind"] == "log-hash"  # no import recorded a split
    info = r.info
    sizes = info["pool_sizes"]
    assert sizes == [round(0.1 * info["train_states"]), round(0.2 * info["train_states"])]
    assert info["val_states"] > 0 and info["val_logs"] > 0
    assert info["train_states"] + info["val_states"] + info["test_states"] == len(load_states(Lake(retrain_lake)))
    for row in r.rows:
        assert row["pool_size"] == sizes[row["round"] - 1]
        assert 0 < row["minADE_10"] <= row["minADE_5"] <= row["minADE_1"]
        assert row["minADE_5"] < info["constant_velocity"]["minADE_5"]  # even a tiny model beats the floor
        assert np.isfinite(row["val_minADE_5"]) and row["val_minADE_5"] > 0
        if row["policy"] != "random":
            assert row["novel_picks"] + row["familiar_picks"] + row["random_fill_picks"] > 0
    # per-stratum scores: the strata partition the test split, so their weighted mean is the plain mean
    counts = info["test_strata"]
    assert sum(counts.values()) == info["test_states"]
    for row in r.rows:
        parts = {k: row[f"minADE_5_{k}"] for k in counts if counts[k]}
        weighted = sum(counts[k] * v for k, v in parts.items()) / info["test_states"]
        assert weighted == pytest.approx(row["minADE_5"], rel=1e-9)
        assert row["minADE_5_balanced"] == pytest.approx(np.mean(list(parts.values())), rel=1e-12)
        assert all(np.isnan(row[f"minADE_5_{k}"]) for k in counts if not counts[k])
    a0 = [x for x in r.rows if x["policy"] == "active" and x["alpha"] == 0.0 and x["round"] == 2]
    assert all(x["novel_picks"] == 0 for x in a0)
    sv = [x for x in r.rows if x["policy"] == "schedule-val"]
    assert [(x["seed"], x["round"]) for x in sv] == [(0, 1), (0, 2), (1, 1), (1, 2)]
    for x in sv:
        scores = dict(kv.split(":") for kv in x["val_candidates"].split())
        assert sorted(float(a) for a in scores) == sorted(info["schedule_candidates"]) == [0.0, 0.5, 1.0]
        assert x["alpha"] in info["schedule_candidates"]
        best = min(scores.items(), key=lambda kv: (float(kv[1]), float(kv[0])))
        assert x["alpha"] == float(best[0]) and x["val_minADE_5"] == pytest.approx(float(best[1]), abs=1e-4)
    with open(r.files["csv"]) as f:
        assert len(list(csv.DictReader(f))) == len(r.rows)
    for k in ("table", "figure", "figure_curve", "summary"):
        assert Path(r.files[k]).stat().st_size > 0
    table = Path(r.files["table"]).read_text()
    assert rerender(r.out_dir)["table"] == r.files["table"]  # runs.csv holds everything the tables need
    assert Path(r.files["table"]).read_text() == table
    assert "| 10% |" in table and "| 20% |" in table and "schedule-val" in table and "Against the target" in table
    assert "By stratum of test states" in table and "**balanced**" in table
    assert "#### Summary (log-hash split, model mlp)" in table and "Δ balanced − random [95 % CI]" in table
    summ = summarise(r.rows)
    assert [s["pool_share"] for s in summ] == [0.1, 0.2]
    for s in summ:
        by_cfg: dict[tuple[float, float], list[float]] = {}
        for x in r.rows:
            if x["policy"] == "active" and x["pool_share"] == s["pool_share"]:
                by_cfg.setdefault((x["alpha"], x["beta"]), []).append(x["minADE_5"])
        assert all(len(v) == 2 for v in by_cfg.values())  # both seeds
        assert s["best"] == pytest.approx(min(np.mean(v) for v in by_cfg.values()))
        assert s["best_diff"] == pytest.approx(s["best"] - s["random"])
        assert set(s["schedules"]) == {"schedule-share", "schedule-val"}


def test_validation_schedule_deterministic_and_disjoint_from_test(retrain_lake: Path) -> None:  # noqa: F811
    states = load_states(Lake(retrain_lake))
    test, val = split_masks(states.log_id)
    assert val.any() and test.any()
    assert not set(states.log_id[val]) & set(states.log_id[test])
    train = states.take(np.flatnonzero(~test & ~val))
    ctx = ExperimentContext(
        train, states.take(np.flatnonzero(test)), states.take(np.flatnonzero(val)),
        (round(0.1 * len(train)), round(0.25 * len(train))), (0.1, 0.25),
        TrainConfig(epochs=1, min_steps=20, batch_size=128, model=ModelConfig(hidden=16, layers=1)),
        candidates=(0.0, 0.6, 1.0))
    job = Job("schedule-val", None, 0.4, 3)
    a, b = run_job(ctx, job), run_job(ctx, job)
    strip = [{k: v for k, v in row.items() if k != "train_seconds"} for row in a]
    assert strip == [{k: v for k, v in row.items() if k != "train_seconds"} for row in b]
    assert all(row["alpha"] in ctx.candidates for row in a)
    assert [row["pool_size"] for row in a] == list(ctx.sizes)
    # the first round's choice is the fixed-α job of that α (same selection seed, same training seed)
    fixed = run_job(ctx, Job("active", a[0]["alpha"], 0.4, 3))
    assert fixed[0]["minADE_5"] == pytest.approx(a[0]["minADE_5"], rel=1e-12)


def test_knn_predictor_exact_on_its_own_states() -> None:
    rng = np.random.default_rng(0)
    n = 50
    past = rng.normal(size=(n, 4, 2))
    v, a, h = rng.uniform(0, 15, n), rng.normal(size=n), rng.normal(0, 0.1, n)
    fut = rng.normal(size=(n, 12, 2)) * 5
    m = KnnPredictor(10).fit(past, v, a, h, fut)
    pred, prob = m.predict(past[:5], v[:5], a[:5], h[:5])
    assert pred.shape == (5, 10, 12, 2) and prob.shape == (5, 10)
    np.testing.assert_allclose(prob.sum(axis=1), 1.0)
    assert (np.diff(prob, axis=1) <= 1e-12).all()  # most probable = nearest
    np.testing.assert_allclose(pred[:, 0], fut[:5], atol=1e-9)  # its own future, exactly
    assert KnnPredictor(10).fit(past[:3], v[:3], a[:3], h[:3], fut[:3]).predict(past, v, a, h)[0].shape[1] == 3


def test_quick_experiment_knn(retrain_lake: Path, tmp_path: Path) -> None:  # noqa: F811
    r = run_experiment(retrain_lake, quick=True, model="knn", alphas=(0.0, 1.0), betas=(1.0,),
                       out_dir=tmp_path / "knn")
    assert r.info["model"] == "knn" and len(r.rows) == (2 + 3) * 2 * 2
    assert all(0 < x["minADE_10"] <= x["minADE_5"] for x in r.rows)


def _rows(effects: dict[float, dict[float, float]], seeds: int = 3) -> list[dict[str, object]]:
    """Hand-made rows: random = 2 − share; active (α) = random + effects[share][α] + seed noise."""
    rows: list[dict[str, object]] = []
    for share, eff in effects.items():
        for s in range(seeds):
            base = {"seed": s, "pool_share": share, "pool_size": int(share * 100), "minADE_10": 1.0}
            noise = 0.01 * (s - 1)
            rows.append({**base, "policy": "random", "alpha": None, "beta": None, "minADE_5": 2 - share + noise})
            for a, e in eff.items():
                rows.append({**base, "policy": "active", "alpha": a, "beta": 0.2,
                             "minADE_5": 2 - share + e + noise + 0.002 * s * a})
            rows.append({**base, "policy": "schedule-val", "alpha": max(eff, key=lambda a: -eff[a]), "beta": 0.2,
                         "minADE_5": 2 - share + min(eff.values()) + 0.001 + noise})
    return rows


def test_against_target_on_hand_made_rows() -> None:
    rising = {0.1: {0.0: -0.05, 1.0: 0.1}, 0.2: {0.0: -0.02, 1.0: 0.01}, 0.3: {0.0: 0.01, 1.0: -0.04},
              0.4: {0.0: 0.02, 1.0: -0.05}, 0.5: {0.0: 0.03, 1.0: -0.06}}
    t = against_target(_rows(rising))
    assert t["best_alpha"] == [0.0, 0.0, 1.0, 1.0, 1.0]
    assert t["met_every_size"] and t["met_beyond_1se"] and t["met_rising"]
    # the schedule is 0.001 above the best fixed α = 0 at 10-20 % (zero spread: not within one SE)
    # and 0.001 below the best fixed α = 1 at 30-50 %
    assert t["schedule-val"]["beats"] == t["schedule-val"]["matches_or_beats"] == [0.3, 0.4, 0.5]
    assert t["schedule-val"]["met"]
    falling = {k: {0.0: v[1.0], 1.0: v[0.0]} for k, v in rising.items()}
    t = against_target(_rows(falling))
    assert t["best_alpha"] == [1.0, 1.0, 0.0, 0.0, 0.0] and not t["met_rising"]
    worse = {k: {0.0: 0.05, 1.0: 0.06} for k in rising}
    t = against_target(_rows(worse))
    assert t["active_le_random"] == [] and not t["met_every_size"] and not t["met_beyond_1se"]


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
    assert s["heldout_diff"] == pytest.approx(d.mean())  # one configuration: held-out = in-sample
    assert "-0.400 ± 0.058" in markdown(rows)


def test_experiment_cli_knn(retrain_lake: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # noqa: F811
    import json

    from curation.cli import main

    out = tmp_path / "cli-knn"
    assert main(["experiment", "--lake", str(retrain_lake), "--quick", "--model", "knn", "--seeds", "0",
                 "--workers", "1", "--out", str(out), "--json", "-q"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["info"]["model"] == "knn"
    with open(out / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == (3 * 2 + 3) * 2 and {r["policy"] for r in rows} >= {"active", "random", "schedule-val"}
    with pytest.raises(SystemExit) as exc:  # argparse: usage error
        main(["experiment", "--lake", str(retrain_lake), "--model", "pgp", "--out", str(out)])
    assert exc.value.code == 2
