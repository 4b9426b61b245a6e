"""Fault injection between nights, through the job's public entry (``curation nightly``): inputs
removed, truncated or replaced after they were processed never lose a curated state or a label
without a count; ``curation states --prune`` removes them on request and counts what it orphans.
Also the nights that used to crash: a TOML value of the wrong type, a night whose every row is
quarantined, and a log id with '@' in the report. Assertions are on states, labels and runs only.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from curation.cli import main
from curation.errors import EXIT_NOTHING_NEW, EXIT_OK, EXIT_USAGE
from curation.lake import Lake
from curation.states import run_states
from curation.synth import SynthConfig, synthesize

TOML = "[select]\nbudget = 60\nalpha = 0.5\nbeta = 0.4\nseed = 3\n"


def _night(lake: Path, cfg: Path) -> int:
    return main(["nightly", "--lake", str(lake), "--config", str(cfg), "-q"])


def _state_ids(lake: Path) -> set[str]:
    return set(Lake(lake).read("trajectory_states", columns=["state_id"]).column("state_id").to_pylist())


def _last_run(lake: Path, command: str) -> dict:
    runs = sorted((r for r in Lake(lake).read("runs").to_pylist() if r["command"] == command),
                  key=lambda r: r["started_at"])
    return {**runs[-1], "counts": json.loads(runs[-1]["counts"])}


@pytest.fixture(scope="module")
def labeled_night(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two days of a two-vehicle fleet after one night, its manifest labeled."""
    base = tmp_path_factory.mktemp("faults")
    lake = base / "lake"
    synthesize(lake, SynthConfig(vehicles=2, days=2, seed=11, rows_target=30_000))
    cfg = base / "n.toml"
    cfg.write_text(TOML)
    assert _night(lake, cfg) == EXIT_OK
    manifests = sorted((lake / "manifests").iterdir())
    assert main(["labels", "add", "--lake", str(lake), "--manifest", str(manifests[-1]), "--no-retag", "-q"]) == 0
    assert Lake(lake).read("labels").num_rows == 60
    return lake, cfg


def _files(lake: Path) -> list[Path]:
    return sorted((lake / "drive_logs").rglob("*.parquet"))


def remove_file(lake: Path) -> None:
    _files(lake)[0].unlink()


def truncate_file(lake: Path) -> None:
    f = _files(lake)[0]
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 3])


def replace_file(lake: Path) -> None:
    """The file's content replaced by a shorter re-upload: its first third of rows."""
    f = _files(lake)[0]
    t = pq.read_table(f)
    pq.write_table(t.slice(0, t.num_rows // 3), f)


def remove_date(lake: Path) -> None:
    shutil.rmtree(_files(lake)[0].parent.parent)


def garbage_over_file(lake: Path) -> None:
    _files(lake)[-1].write_bytes(np.random.default_rng(0).bytes(5000))


FAULTS: dict[str, Callable[[Path], None]] = {
    "remove_one_file": remove_file,
    "truncate_one_file": truncate_file,
    "replace_one_file": replace_file,
    "remove_a_whole_date": remove_date,
    "garbage_over_one_file": garbage_over_file,
}


@pytest.mark.parametrize("fault", list(FAULTS), ids=list(FAULTS))
def test_no_state_or_label_lost_without_a_count(labeled_night: tuple[Path, Path], tmp_path: Path,
                                                fault: str) -> None:
    src, cfg = labeled_night
    lake = tmp_path / "lake"
    shutil.copytree(src, lake)
    before = _state_ids(lake)
    labels = set(Lake(lake).read("labels").column("state_id").to_pylist())
    FAULTS[fault](lake)

    # the oracle: what the damaged input alone gives (a fresh lake of the same drive logs)
    fresh = tmp_path / "fresh"
    shutil.copytree(lake / "drive_logs", fresh / "drive_logs")
    run_states(fresh)
    rebuilt = _state_ids(fresh)
    lost = before - rebuilt  # the curated states whose input is gone

    assert _night(lake, cfg) in (EXIT_OK, EXIT_NOTHING_NEW)
    after = _state_ids(lake)
    assert before <= after  # nothing dropped
    assert after == before | rebuilt
    states_run = _last_run(lake, "states")
    counts = states_run["counts"]
    assert lost, "the fault must take some input away"
    if fault == "remove_a_whole_date":
        assert counts["dates_without_input"] and counts.get("states_kept_without_input", 0) == 0
    else:
        assert counts["states_kept_without_input"] == len(lost)
    assert labels <= set(Lake(lake).read("labels").column("state_id").to_pylist())
    assert labels <= after  # no label points at nothing

    # on request, the states without input go, and the labels they orphan are counted
    assert main(["states", "--lake", str(lake), "--prune", "-q"]) == EXIT_OK
    assert _state_ids(lake) == rebuilt
    pruned = _last_run(lake, "states")["counts"]
    assert pruned["states_pruned"] == len(lost)
    assert pruned.get("labels_orphaned", 0) == len(labels & lost)
    assert set(Lake(lake).read("labels").column("state_id").to_pylist()) >= labels  # labels are kept


# ---- the nights that used to crash ---------------------------------------------------------------

BAD_TYPES = {
    "budget_true": "[select]\nbudget = true\n",
    "budget_string": "[select]\nbudget = \"100\"\n",
    "budget_float": "[select]\nbudget = 10.5\n",
    "alpha_string": "[select]\nalpha = \"0.5\"\n",
    "seed_list": "[select]\nseed = [1]\n",
    "tau_bool": "[cluster]\ntau = false\n",
    "max_gap_table": "[states]\nmax_gap_s = { a = 1 }\n",
    "backend_int": "[run]\nbackend = 1\n",
    "stale_lock_string": "[run]\nstale_lock_hours = \"12\"\n",
    "section_not_a_table": "select = 3\n",
}


@pytest.mark.parametrize("text", list(BAD_TYPES.values()), ids=list(BAD_TYPES))
def test_a_config_value_of_the_wrong_type_stops_before_any_stage(tmp_path: Path, text: str,
                                                                 capsys: pytest.CaptureFixture) -> None:
    from tests.states.test_bad_input import make_base

    lake = tmp_path / "lake"
    make_base(lake)
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert _night(lake, cfg) == EXIT_USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.toml" in err[0], err
    assert not (lake / "tables").exists()  # no stage ran


def test_a_night_whose_every_row_is_quarantined_ends_cleanly(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Every timestamp in nanoseconds (out of range as µs): all rows quarantined, no state; the night
    ends cleanly with a summary saying so instead of an IndexError."""
    from tests.states.test_bad_input import T0, A, put, straight, with_col

    lake = tmp_path / "lake"
    t = straight("a", 30, yaw=0.0, start=T0)
    put(lake, A, with_col(t, "timestamp_us", t.column("timestamp_us").to_numpy() * 1000, pa.int64()))
    cfg = tmp_path / "n.toml"
    cfg.write_text(TOML)
    code = main(["nightly", "--lake", str(lake), "--config", str(cfg), "--json"])
    out = capsys.readouterr()
    assert code == EXIT_OK, out.err  # a partition was processed: its rows are all in quarantine
    assert "Traceback" not in out.err and "error:" not in out.err
    assert "clustering and selection skipped (quarantined: {'timestamp_out_of_range': 301})" in out.err
    assert Lake(lake).read("trajectory_states").num_rows == 0
    q = Lake(lake).read("quarantine")
    assert set(q.column("reason").to_pylist()) == {"timestamp_out_of_range"} and q.num_rows == t.num_rows
    night = _last_run(lake, "nightly")
    assert night["status"] == "success"


def test_report_on_a_log_id_with_at_signs(tmp_path: Path) -> None:
    """State ids are '{log_id}@{timestamp_us}'; a log id with '@' in it must not break the report."""
    from tests.states.test_bad_input import T0, put, straight

    lake = tmp_path / "lake"
    for i, log_id in enumerate(["drive@2024@v1", "plain", "x@"]):
        put(lake, f"drive_logs/date=2024-01-01/vehicle_id=v{i}/part-00000.parquet",
            straight(log_id, 60, yaw=0.3 * i, start=T0 + i * 1_000_000, x0=100.0 * i))
    cfg = tmp_path / "n.toml"
    cfg.write_text("[select]\nbudget = 20\nalpha = 0.5\nbeta = 0.4\nseed = 3\n")
    assert _night(lake, cfg) == EXIT_OK
    assert main(["report", "--lake", str(lake), "--out", str(tmp_path / "r.html"), "-q"]) == EXIT_OK
    assert (tmp_path / "r.html").stat().st_size > 0


def test_selection_and_the_night_import_no_torch(tmp_path: Path) -> None:
    """The core install has no PyTorch: nothing the nightly job runs may import it."""
    code = ("import sys; sys.modules['torch'] = None\n"  # import torch now raises ImportError
            "import curation.select, curation.select.stage, curation.nightly, curation.splits, curation.report\n"
            "from curation.cli import main\n"
            "assert 'torch' not in [m for m in sys.modules if sys.modules[m] is not None]\n")
    p = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120,
                       env={"PYTHONPATH": str(Path(__file__).parents[2]), "PATH": "/usr/bin:/bin"})
    assert p.returncode == 0, p.stderr
