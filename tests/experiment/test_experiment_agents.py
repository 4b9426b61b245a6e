"""The experiment on imported tracked agents: a nuScenes-layout dataroot (devkit tables, the
prediction challenge's split) imported, turned into states and clustered; the official split, the
quick run with 2 seeds, the summary table with its 95 % intervals, and the user's own training
command run once per pool."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from curation.experiment import ci95, experiment_splits, run_experiment, summary_table
from curation.importers import import_nuscenes_agents
from curation.lake import Lake
from curation.retrain import RetrainError
from tests.importers.realistic import nuscenes_agent_fleet
from tests.retrain.conftest import retrain_lake, retrain_lake_src  # noqa: F401  (fixtures)


@pytest.fixture(scope="module")
def agents_lake(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, list[str]]]:
    from curation.cluster.stage import run_cluster
    from curation.states import run_states

    root = tmp_path_factory.mktemp("agents")
    fleet = nuscenes_agent_fleet(root / "nuscenes")
    lake = root / "lake"
    import_nuscenes_agents(fleet.root, fleet.version, lake=lake, split_scenes=fleet.splits_file)
    run_states(lake)
    run_cluster(lake)
    lists = json.loads(fleet.splits_file.read_text())
    scene_of = {a.instance: a.scene for a in fleet.agents}
    return lake, {split: sorted(i for i, s in scene_of.items() if s in scenes) for split, scenes in lists.items()}


def test_official_split_is_used(agents_lake: tuple[Path, dict[str, list[str]]]) -> None:
    lake, logs = agents_lake
    sp = experiment_splits(Lake(lake))
    assert sp.kind == "official" and sp.source == "nuscenes" and sp.validation == "official"
    # prediction challenge: train → selection pool, train_val → validation, val → test
    assert set(sp.train.log_id) <= set(logs["train"]) and len(set(sp.train.log_id)) > 20
    assert set(sp.val.log_id) <= set(logs["train_val"]) and set(sp.test.log_id) <= set(logs["val"])
    assert sp.unassigned_states == 0
    hashed = experiment_splits(Lake(lake), split="hash")
    assert hashed.kind == "log-hash" and set(hashed.test.log_id) != set(sp.test.log_id)


def test_quick_experiment_on_agents(agents_lake: tuple[Path, dict[str, list[str]]], tmp_path: Path) -> None:
    from curation.cli import main

    lake, logs = agents_lake
    out = tmp_path / "quick"
    assert main(["experiment", "--lake", str(lake), "--quick", "--model", "knn", "--workers", "1",
                 "--out", str(out), "-q"]) == 0
    info = json.loads((out / "summary.json").read_text())
    assert info["info"]["split"]["kind"] == "official" and info["info"]["seeds"] == [0, 1]
    assert info["info"]["test_logs"] == len({x for x in logs["val"]} & set(
        Lake(lake).read("trajectory_states", columns=["log_id"]).column("log_id").to_pylist()))
    table = (out / "table.md").read_text()
    assert "#### Summary (official split, model knn)" in table and "95 % CI" in table
    summ = json.loads((out / "summary.json").read_text())["summary_table"]
    assert {r["pool_share"] for r in summ} == {0.1, 0.2}
    for r in summ:
        assert np.isfinite(r["means"]["minADE_5"]) and np.isfinite(r["means"]["minADE_5_balanced"])
        for d in r["vs_random"].values():
            assert d["seeds"] == 2 and d["lo"] <= d["diff"] <= d["hi"]


# the user's "model": the constant-velocity-and-yaw-rate floor (curation.retrain.baseline.rollout, written
# out) for every test state; it also writes how many
# training states it was given, so the test can see one run per pool
COMMAND = '''
import sys
from pathlib import Path
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
train, test, out = sys.argv[1:4]
n = pq.read_table(train).num_rows
assert "fut_xy" in pq.read_table(train).column_names and "fut_xy" not in pq.read_table(test).column_names
t = pq.read_table(test)
v, h = np.asarray(t.column("v"))[:, None], np.asarray(t.column("h"))[:, None]
s = 0.5 * np.arange(1, 13)[None, :]
small = np.abs(h) < 1e-6
sh = np.where(small, 1.0, h)
x = np.where(small, v * s * (1 - (h * s) ** 2 / 6), v * np.sin(h * s) / sh)
y = np.where(small, v * s * h * s / 2, v * (1 - np.cos(h * s)) / sh)
fut = np.stack([x, y], axis=-1).tolist()
pq.write_table(pa.table({"state_id": t.column("state_id"), "mode": pa.array([0] * len(v)),
                         "prob": pa.array([1.0] * len(v)), "fut_xy": pa.array(fut)}),
               Path(out) / "predictions.parquet")
(Path(out) / "n_train.txt").write_text(str(n))
'''


def test_experiment_runs_the_users_command(agents_lake: tuple[Path, dict[str, list[str]]], tmp_path: Path) -> None:
    lake, _ = agents_lake
    script = tmp_path / "train.py"
    script.write_text(COMMAND)
    out = tmp_path / "cmd"
    r = run_experiment(lake, quick=True, alphas=(0.0, 1.0), betas=(1.0,), schedule_candidates=(0.0, 1.0),
                       out_dir=out, command=f"{sys.executable} {script} {{train_manifest}} {{test_manifest}} "
                                            "{output_dir}")
    assert r.info["model"] == "command" and len(r.rows) == (2 + 3) * 2 * 2
    # one run per (job, round), plus one per candidate of the validation schedule
    runs = sorted(out.glob("command/*/*/n_train.txt"))
    assert len(runs) == (2 + 2) * 2 * 2 + 2 * 2 * 2
    sizes = r.info["pool_sizes"]
    for p in runs:
        assert int(p.read_text()) == sizes[int(p.parent.name.split("-")[0].removeprefix("round")) - 1]
    # a single-mode constant-velocity predictor: every pool scores what the floor scores
    cv = r.info["constant_velocity"]["minADE_5"]
    assert all(row["minADE_5"] == pytest.approx(cv, rel=1e-9) for row in r.rows)


def test_failing_command_is_reported(agents_lake: tuple[Path, dict[str, list[str]]], tmp_path: Path) -> None:
    lake, _ = agents_lake
    with pytest.raises(RetrainError, match="exited with status 3"):
        run_experiment(lake, quick=True, alphas=(0.0,), betas=(1.0,), seeds=(0,), out_dir=tmp_path / "bad",
                       command=f"{sys.executable} -c 'import sys; sys.exit(3)' {{train_manifest}}")


def test_official_split_required_but_absent(retrain_lake: Path) -> None:  # noqa: F811
    with pytest.raises(ValueError, match="no official split"):
        experiment_splits(Lake(retrain_lake), split="official")


def test_ci95_and_summary_table_on_hand_made_rows() -> None:
    d = [-0.5, -0.3, -0.4]
    lo, hi = ci95(d)
    half = 4.302652729911275 * np.std(d, ddof=1) / np.sqrt(3)  # t(0.975, 2)
    assert (lo, hi) == (pytest.approx(-0.4 - half), pytest.approx(-0.4 + half))
    assert np.isnan(ci95([1.0])[0])
    rows = []
    for seed, (rnd, act) in enumerate([(2.0, 1.5), (2.2, 1.9), (2.4, 2.0)]):
        base = {"seed": seed, "pool_share": 0.1, "pool_size": 10, "minADE_10": 1.0}
        strata = {"minADE_5_unseen": 3.0, "minADE_5_rare": float("nan"), "minADE_5_mid": 1.0, "minADE_5_common": 1.0}
        rows.append({**base, "policy": "random", "alpha": None, "beta": None, "minADE_5": rnd, **strata,
                     "minADE_5_balanced": rnd + 0.1})
        rows.append({**base, "policy": "active", "alpha": 0.4, "beta": 0.2, "minADE_5": act, **strata,
                     "minADE_5_balanced": act})
    t = summary_table(rows)
    assert [r["policy"] for r in t] == ["random", "best fixed (α=0.4, β=0.2)"]
    plain = t[1]["vs_random"]["minADE_5"]
    assert plain["diff"] == pytest.approx(-0.4) and (plain["lo"], plain["hi"]) == (pytest.approx(lo), pytest.approx(hi))
    assert t[1]["vs_random"]["minADE_5_balanced"]["diff"] == pytest.approx(-0.5)
    assert t[0]["means"]["minADE_5_unseen"] == 3.0 and np.isnan(t[0]["means"]["minADE_5_rare"])



def test_worker_processes_give_the_same_rows(agents_lake: tuple[Path, dict[str, list[str]]], tmp_path: Path) -> None:
    """The context goes to each spawned worker once; the rows equal those of the in-process run."""
    lake, _ = agents_lake
    kw = {"quick": True, "model": "knn", "alphas": (0.0, 1.0), "betas": (1.0,), "schedule_candidates": (0.0, 1.0)}
    one = run_experiment(lake, out_dir=tmp_path / "one", workers=1, **kw)
    two = run_experiment(lake, out_dir=tmp_path / "two", workers=2, **kw)

    def strip(rows: list[dict]) -> list[dict]:  # NaN (an empty stratum) compared as None
        return [{k: None if isinstance(v, float) and np.isnan(v) else v for k, v in r.items() if k != "train_seconds"}
                for r in rows]
    assert strip(one.rows) == strip(two.rows) and len(one.rows) == (2 + 3) * 2 * 2
