"""End-to-end CLI: synth → states → sql, the --json line, errors and exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from curation.cli import main


def last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_synth_states_sql_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lake = tmp_path / "lake"
    assert main(["synth", "--lake", str(lake), "--vehicles", "2", "--days", "2", "--seed", "1", "--json"]) == 0
    s = last_json(capsys.readouterr().out)
    assert s["status"] == "ok" and s["dates"] == 2 and s["rows"] > 10_000

    assert main(["states", "--lake", str(lake), "--json"]) == 0
    out = capsys.readouterr().out
    assert "trajectory-states" in out.splitlines()[0]
    st = last_json(out)
    assert st["dates"] == ["2024-01-01", "2024-01-02"] and st["counts"]["states"] > 1000

    assert main(["states", "--lake", str(lake), "--json"]) == 0
    again = last_json(capsys.readouterr().out)
    assert again["dates"] == [] and again["skipped_dates"] == ["2024-01-01", "2024-01-02"]

    assert main(["sql", "--lake", str(lake), "--format", "json",
                 "SELECT count(*) AS n FROM trajectory_states"]) == 0
    rows = capsys.readouterr().out.strip().splitlines()
    assert json.loads(rows[0]) == {"n": st["counts"]["states"]}

    assert main(["sql", "--lake", str(lake), "--format", "csv",
                 "SELECT date, count(*) AS n FROM trajectory_states GROUP BY date ORDER BY date"]) == 0
    csv_rows = capsys.readouterr().out.strip().splitlines()
    assert csv_rows[0] == "date,n" and len(csv_rows) == 3


def test_errors_are_one_line_with_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["states", "--lake", str(tmp_path / "missing"), "--json"]) == 1
    cap = capsys.readouterr()
    assert cap.err.count("\n") == 1 and "no drive logs" in cap.err
    assert last_json(cap.out)["status"] == "error"

    (tmp_path / "lake" / "drive_logs").mkdir(parents=True)
    assert main(["sql", "--lake", str(tmp_path / "lake"), "SELECT * FROM no_such_table"]) == 1
    assert "no_such_table" in capsys.readouterr().err

    assert main(["synth", "--lake", str(tmp_path / "x"), "--vehicles", "1", "--seed", "-5"]) == 2
    assert "seed" in capsys.readouterr().err

    with pytest.raises(SystemExit) as e:
        main(["states"])  # --lake is required
    assert e.value.code == 2


def test_console_script_runs(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "curation.cli", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("curation ")


def test_cli_subprocess_exit_codes_on_bad_input(tmp_path: Path) -> None:
    """The console entry point exits 0 on a lake with bad files (they are quarantined), every time."""
    lake = tmp_path / "lake"
    assert main(["synth", "--lake", str(lake), "--vehicles", "1", "--rows", "20000", "-q"]) == 0
    bad = lake / "drive_logs" / "date=2024-01-01" / "broken.parquet"
    bad.write_bytes(b"PAR1 this is not a parquet file")
    for _ in range(3):
        r = subprocess.run([sys.executable, "-m", "curation.cli", "states", "--lake", str(lake), "--date",
                            "2024-01-01", "--json", "-q"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout.strip().splitlines()[-1])
        assert out["counts"]["files_skipped"] == {"corrupt_file": 1}


def test_the_curation_loop_from_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """synth → states → cluster → select → labels add (re-tags) → the next selection avoids the
    clusters that became familiar, and their states are no longer novel."""
    import pyarrow.compute as pc

    from curation.lake import Lake

    lake = tmp_path / "lake"
    assert main(["synth", "--lake", str(lake), "--vehicles", "2", "--rows", "60000", "-q"]) == 0
    assert main(["states", "--lake", str(lake), "-q"]) == 0
    assert main(["cluster", "--lake", str(lake), "--exact-max-pairs", "-1", "-q"]) == 2
    assert main(["cluster", "--lake", str(lake), "--resolution", "nan", "-q"]) == 2
    assert main(["cluster", "--lake", str(lake), "--exact-max-pairs", "1e8", "--max-pairs", "3e7",
                 "--resolution", "0.2", "-q"]) == 0
    import json

    runs = [r for r in Lake(lake).read("runs").to_pylist() if r["command"] == "cluster"]
    config = json.loads(runs[-1]["params"])["config"]
    assert config["exact_max_pairs"] == 1e8 and config["max_pairs"] == 3e7 and config["resolution"] == 0.2
    capsys.readouterr()
    assert main(["select", "--lake", str(lake), "--budget", "50", "--alpha", "1", "--beta", "0.2", "--json"]) == 0
    sel = last_json(capsys.readouterr().out)
    assert sel["counts"]["selected"] == 50
    manifest = Path(sel["manifest_dir"])
    assert (manifest / "manifest.parquet").is_file() and (manifest / "manifest.jsonl").is_file()
    picked = Lake(lake).read("selections").column("cluster_id").to_pylist()
    from curation.retrain.data import is_test_log, test_split_mask

    chosen_logs = set(Lake(lake).read("selections").column("log_id").to_pylist())
    in_test = int(test_split_mask(Lake(lake).read("trajectory_states").column("log_id")).sum())
    assert sel["counts"]["excluded_test_states"] == in_test
    assert not any(is_test_log(lg) for lg in chosen_logs)
    assert main(["labels", "add", "--lake", str(lake), "--manifest", str(manifest), "--json"]) == 0
    lab = last_json(capsys.readouterr().out)
    assert lab["added"] == 50 and lab["tag"]["counts"]["labeled_states"] == 50
    from curation.tagged import tagged_states

    t = tagged_states(Lake(lake), columns=["cluster_id", "is_novel"])
    in_picked = pc.is_in(t.column("cluster_id"), pa_array(picked))
    assert not any(t.filter(in_picked).column("is_novel").to_pylist())  # their clusters are familiar now
    assert main(["select", "--lake", str(lake), "--budget", "50", "--alpha", "1", "--beta", "0.2", "--seed", "1",
                 "--json"]) == 0
    again = last_json(capsys.readouterr().out)
    second = Lake(lake).read("selections").filter(pc.equal(Lake(lake).read("selections").column("run_id"),
                                                           again["run_id"]))
    novel = second.filter(pc.is_in(second.column("reason"), pa_array(["novel_cluster", "novel_singleton"])))
    assert novel.num_rows > 0
    assert not set(novel.column("cluster_id").to_pylist()) & set(picked)


def pa_array(values: list) -> "object":
    import pyarrow as pa

    return pa.array(values)


def test_import_sumo_then_states(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    steps = "".join(
        f'<timestep time="{t / 10:.2f}"><vehicle id="car0" x="{100 + 1.5 * t:.3f}" y="50.000" angle="90.00" '
        f'speed="15.00"/></timestep>' for t in range(0, 150)
    )
    fcd = tmp_path / "fcd.xml"
    fcd.write_text(f"<fcd-export>{steps}</fcd-export>")
    lake = tmp_path / "lake"
    assert main(["import", "sumo", "--fcd", str(fcd), "--lake", str(lake), "--json"]) == 0
    s = last_json(capsys.readouterr().out)
    assert s["rows"] == 150 and s["logs"] == 1
    assert main(["states", "--lake", str(lake), "--json"]) == 0
    st = last_json(capsys.readouterr().out)
    assert st["counts"]["states"] == 14  # 15 s of log at 10 Hz: keyframes 2.0 … 8.5 s


def test_demo_runs_the_nightly_job(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lake = tmp_path / "demo"
    assert main(["demo", "--lake", str(lake), "--vehicles", "1", "--days", "1", "--json"]) == 0
    out = last_json(capsys.readouterr().out)
    assert out["nightly"]["exit_code"] == 0 and out["nightly"]["steps"]["select"]["selected"] == 1000
    assert Path(out["report"]).is_file() and "<h2>Why and how much: the selection</h2>" in Path(out["report"]).read_text()
    assert main(["demo", "--lake", str(lake), "-q"]) == 0  # a second run finds nothing new and says so


def test_resolution_line():
    from curation.cli import resolution_line

    assert resolution_line({"exact": True}).startswith("exact")
    line = resolution_line({"exact": False, "resolution": "micro-clusters of radius 1 (= 0.1 tau)"})
    assert "approximate" in line and "radius 1" in line and "docs/benchmarks/" in line
