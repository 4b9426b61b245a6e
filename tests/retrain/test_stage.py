"""The retraining job on a small clustered lake: tables, model files, the user-command hook."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest

from curation.labels.stage import add_labels
from curation.lake import Lake
from curation.retrain import (
    METRIC_NAMES,
    ReferencePredictor,
    RetrainError,
    TrainConfig,
    command_argv,
    compute_metrics,
    constant_velocity,
    load_states,
    read_metrics,
    run_retrain,
    test_split_mask,
)
from curation.retrain.model import ModelConfig
from curation.select import run_select

FAST = TrainConfig(epochs=1, min_steps=30, batch_size=256, model=ModelConfig(hidden=32, layers=1))

CV_SCRIPT = textwrap.dedent("""
    import sys, numpy as np, pyarrow as pa, pyarrow.parquet as pq
    from curation.retrain.baseline import constant_velocity
    train, test, out = sys.argv[1], sys.argv[2], sys.argv[3]
    assert "fut_xy" in pq.read_table(train).column_names
    t = pq.read_table(test)
    assert "fut_xy" not in t.column_names
    n = t.num_rows
    pred, prob = constant_velocity(np.asarray(t.column("v")), np.asarray(t.column("h")), modes=3)
    ids = np.repeat(np.asarray(t.column("state_id").to_pylist(), dtype=object), 3)
    rows = pa.table({"state_id": ids.tolist(), "mode": np.tile(np.arange(3), n),
                     "prob": prob.reshape(-1), "fut_xy": pred.reshape(n * 3, 12, 2).tolist()})
    pq.write_table(rows.take(np.random.default_rng(0).permutation(n * 3)), out + "/predictions.parquet")
""")


@pytest.fixture
def labeled_lake(retrain_lake: Path) -> tuple[Path, Path]:
    s = run_select(retrain_lake, budget=1500, alpha=0.5, beta=0.5, seed=0)
    add_labels(retrain_lake, s.manifest_path)
    return retrain_lake, Path(s.manifest_path)


def test_run_retrain_writes_metrics_model_and_run(labeled_lake: tuple[Path, Path]) -> None:
    root, manifest = labeled_lake
    s = run_retrain(root, manifest=manifest, epochs=1, seed=3, train_config=FAST)
    lake = Lake(root)
    states = load_states(lake)
    test = test_split_mask(states.log_id.tolist())
    assert s.test_states == int(test.sum()) > 0
    labeled_ids = set(lake.read("labels", columns=["state_id"]).column("state_id").to_pylist())
    in_train = np.isin(states.state_id, list(labeled_ids)) & ~test
    assert s.pool_size == int(in_train.sum()) > 0
    assert s.counts["labeled_in_test_logs_dropped"] + s.pool_size == len(labeled_ids)
    m = read_metrics(lake)
    assert m.num_rows == 2 * len(METRIC_NAMES)
    assert set(m.column("model").to_pylist()) == {"reference", "constant_velocity"}
    assert set(m.column("manifest_run_id").to_pylist()) == {manifest.parent.name}
    assert set(m.column("pool_size").to_pylist()) == {s.pool_size}
    assert set(m.column("seed").to_pylist()) == {3}
    model = ReferencePredictor.load(root / "models" / s.run_id)
    held = states.take(np.flatnonzero(test))
    again = compute_metrics(*model.predict(held.past, held.v, held.a, held.h), held.fut)
    assert again["minADE_5"] == pytest.approx(s.metrics["reference"]["minADE_5"])
    cv = compute_metrics(*constant_velocity(held.v, held.h), held.fut)
    assert s.metrics["constant_velocity"] == pytest.approx(cv)
    runs = lake.read("runs").filter(pc.equal(lake.read("runs").column("command"), "retrain"))
    assert runs.column("status").to_pylist() == ["success"]
    assert runs.column("run_id").to_pylist() == [s.run_id]


def test_user_command_is_scored_with_the_same_metrics(labeled_lake: tuple[Path, Path], tmp_path: Path) -> None:
    root, _ = labeled_lake
    script = tmp_path / "my trainer.py"  # a space: the placeholders must stay single arguments
    script.write_text(CV_SCRIPT)
    cmd = f'{sys.executable} "{script}" {{train_manifest}} {{test_manifest}} {{output_dir}}'
    s = run_retrain(root, command=cmd)
    assert set(s.metrics) == {"custom", "constant_velocity"}
    states = load_states(Lake(root))
    held = states.take(np.flatnonzero(test_split_mask(states.log_id.tolist())))
    expected = compute_metrics(*constant_velocity(held.v, held.h, modes=3), held.fut)
    assert s.metrics["custom"] == pytest.approx(expected)
    assert s.metrics["custom"]["minADE_5"] < s.metrics["constant_velocity"]["minADE_5"]


@pytest.mark.parametrize(
    ("script", "match"),
    [
        pytest.param("import sys; sys.exit(3)", "status 3", id="non-zero-exit"),
        pytest.param("pass", "no predictions", id="no-predictions-file"),
    ],
)
def test_failing_command_fails_the_run(labeled_lake: tuple[Path, Path], tmp_path: Path, script: str,
                                       match: str) -> None:
    root, _ = labeled_lake
    f = tmp_path / "bad.py"
    f.write_text(script)
    with pytest.raises(RetrainError, match=match):
        run_retrain(root, command=f"{sys.executable} {f} {{output_dir}}")
    runs = Lake(root).read("runs").to_pylist()
    assert [r["status"] for r in runs if r["command"] == "retrain"] == ["failed"]


def test_no_labels_is_an_error(retrain_lake: Path) -> None:
    with pytest.raises(RetrainError, match="empty"):
        run_retrain(retrain_lake, train_config=FAST)


def test_manifest_without_labels_is_an_error(retrain_lake: Path) -> None:
    s = run_select(retrain_lake, budget=10, alpha=0.5, beta=0.5, seed=0)
    with pytest.raises(RetrainError, match="labeled yet"):
        run_retrain(retrain_lake, manifest=s.manifest_path, train_config=FAST)


def test_command_argv_placeholders() -> None:
    argv = command_argv("train --in {train_manifest} --out={output_dir} 'a b'",
                        {"train_manifest": "/x y/t.parquet", "output_dir": "/o"})
    assert argv == ["train", "--in", "/x y/t.parquet", "--out=/o", "a b"]
    with pytest.raises(RetrainError):
        command_argv("   ", {})
