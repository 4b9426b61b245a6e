"""jobs/retrain.py end to end (a subprocess, as a scheduler runs it)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

JOB = Path(__file__).resolve().parents[2] / "jobs" / "retrain.py"


def test_job_fails_with_exit_code_when_nothing_is_labeled(retrain_lake: Path) -> None:
    r = subprocess.run([sys.executable, str(JOB), "--lake", str(retrain_lake), "--epochs", "1"],
                       capture_output=True, text=True)
    assert r.returncode == 1
    assert "retrain failed" in r.stderr and "empty" in r.stderr


@pytest.mark.slow
def test_job_runs_a_user_command(retrain_lake: Path, tmp_path: Path) -> None:
    from curation.labels.stage import import_labels
    from curation.lake import Lake
    import pyarrow as pa
    import pyarrow.parquet as pq

    ids = Lake(retrain_lake).read("trajectory_states", columns=["state_id"]).slice(0, 2000)
    pq.write_table(ids, tmp_path / "ids.parquet")
    import_labels(retrain_lake, tmp_path / "ids.parquet")
    script = tmp_path / "t.py"
    script.write_text(
        "import sys, numpy as np, pyarrow as pa, pyarrow.parquet as pq\n"
        "t = pq.read_table(sys.argv[1]); n = t.num_rows\n"
        "pq.write_table(pa.table({'state_id': t.column('state_id'), 'mode': np.zeros(n, int), 'prob': np.ones(n),"
        " 'fut_xy': np.zeros((n, 12, 2)).tolist()}), sys.argv[2] + '/predictions.parquet')\n")
    r = subprocess.run([sys.executable, str(JOB), "--lake", str(retrain_lake), "--command",
                        f"{sys.executable} {script} {{test_manifest}} {{output_dir}}"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["metrics"]["custom"]["minADE_1"] > 0  # predicting "stand still" scores the mean displacement
    assert set(out["metrics"]) == {"custom", "constant_velocity"}
    _ = pa
