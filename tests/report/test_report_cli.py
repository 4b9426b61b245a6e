"""``curation report`` and ``curation export`` from the command line: their --json line and errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from curation.cli import main


def last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_report_and_export_commands(two_nights_lake: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = two_nights_lake / "r" / "page.html"
    assert main(["report", "--lake", str(two_nights_lake), "--out", str(out), "--map-states", "300",
                 "--seed", "4", "--json", "-q"]) == 0
    assert last_json(capsys.readouterr().out)["report"] == str(out)
    assert "map: 300 of " in out.read_text() and "seed 4" in out.read_text()

    assert main(["export", "--lake", str(two_nights_lake), "--json", "-q"]) == 0
    s = last_json(capsys.readouterr().out)
    assert s["scenes"] > 0 and s["states"] == 150 and s["mcap_scenes"] == 0
    assert {Path(f).name for f in s["files"]} == {"manifest.parquet", "manifest.jsonl", "scenes.json", "scenes.csv"}
    assert Path(s["out"]).parent == two_nights_lake / "exports"


@pytest.mark.parametrize("argv,code,message", [
    (["report", "--run", "nope"], 1, "no run 'nope'"),
    (["export", "--run", "nope"], 1, "no manifest for selection 'nope'"),
    (["export", "--mcap", "/no/such/folder"], 1, "recordings folder /no/such/folder does not exist"),
    (["report", "--map-states", "0"], 2, "--map-states"),
], ids=["report-unknown-run", "export-unknown-run", "export-missing-recordings", "report-bad-cap"])
def test_bad_input_is_one_line_and_an_exit_code(two_nights_lake: Path, capsys: pytest.CaptureFixture[str],
                                                argv: list[str], code: int, message: str) -> None:
    try:
        rc = main([argv[0], "--lake", str(two_nights_lake), *argv[1:]])
    except SystemExit as exc:  # argparse rejects a bad value before the command runs
        rc = exc.code
    assert rc == code
    assert message in capsys.readouterr().err
