"""``add_labels`` (a manifest came back) and ``import_labels`` (labels made elsewhere): exact rows."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from curation.labels import LabelsError, add_labels, import_labels
from curation.lake import Lake
from curation.select import run_select
from curation.select.testing import tagged_state, write_tagged_states

T0 = 1_704_067_200_000_000
S = 1_000_000


@pytest.fixture
def small(tmp_path: Path) -> tuple[Path, Path]:
    """6 states in 2 logs; a manifest selecting 4 of them (α = 1, β = 1: the whole novel pool)."""
    rows = [tagged_state("L1", 0, 1), tagged_state("L1", 1, 1), tagged_state("L1", 2, 2),
            tagged_state("L2", 0, 3), tagged_state("L2", 5, 4), tagged_state("L2", 6, 4)]
    root = tmp_path / "lake"
    lake = write_tagged_states(root, rows)
    # label L1@2 beforehand so that the manifest holds exactly the other 5 minus one (budget 4)
    lake.write("labels", pa.table({"state_id": [f"L1@{T0 + 2 * S}"], "log_id": ["L1"],
                                   "timestamp_us": pa.array([T0 + 2 * S]),
                                   "labeled_at": pa.array([0], pa.timestamp("us", tz="UTC")),
                                   "source": ["import"], "run_id": ["seed-labels"]}))
    s = run_select(root, 4, 0.0, 1.0, seed=0, run_id="sel")
    return root, Path(s.manifest_dir)


def labels_rows(root: Path, run_id: str) -> list[dict]:
    t = Lake(root).read("labels").to_pylist()
    return sorted(({k: r[k] for k in ("state_id", "log_id", "timestamp_us", "manifest_run_id", "source")}
                   for r in t if r["run_id"] == run_id), key=lambda r: r["state_id"])


def manifest_ids(mdir: Path) -> list[str]:
    return sorted(pq.read_table(mdir / "manifest.parquet").column("state_id").to_pylist())


def test_add_full_manifest(small):
    root, mdir = small
    ids = manifest_ids(mdir)
    s = add_labels(root, mdir, run_id="add1")
    assert (s.requested, s.added, s.already_labeled, s.manifest_run_id) == (4, 4, 0, "sel")
    assert labels_rows(root, "add1") == [
        {"state_id": i, "log_id": i.split("@")[0], "timestamp_us": int(i.split("@")[1]),
         "manifest_run_id": "sel", "source": "manifest"} for i in ids]
    again = add_labels(root, mdir / "manifest.parquet", run_id="add2")  # the file path works too
    assert (again.added, again.already_labeled) == (0, 4)
    assert Lake(root).read("labels").num_rows == 5  # no duplicates
    run = [r for r in Lake(root).read("runs").to_pylist() if r["run_id"] == "add1"][0]
    assert run["command"] == "labels add" and json.loads(run["counts"])["added"] == 4


def _write_ids(path: Path, ids: list[str]) -> Path:
    t = pa.table({"state_id": ids})
    if path.suffix == ".parquet":
        pq.write_table(t, path)
    elif path.suffix == ".csv":
        pacsv.write_csv(t, path)
    else:
        path.write_text("".join(json.dumps({"state_id": i}) + "\n" for i in ids))
    return path


@pytest.mark.parametrize("kind", ["list", "parquet", "csv", "jsonl"])
def test_add_partial_batch(small, kind, tmp_path: Path):
    root, mdir = small
    ids = manifest_ids(mdir)[:2]
    arg = ids + [ids[0]] if kind == "list" else _write_ids(tmp_path / f"back.{kind}", ids)
    s = add_labels(root, mdir, state_ids=arg, run_id="part")
    assert (s.requested, s.added, s.counts["partial"]) == (2, 2, True)
    assert [r["state_id"] for r in labels_rows(root, "part")] == ids


def test_add_ids_outside_the_manifest_is_an_error(small):
    root, mdir = small
    outsider = f"L1@{T0 + 2 * S}"  # labeled before, not in the manifest
    with pytest.raises(LabelsError, match=r"1 of 2 .*not in manifest.*L1@"):
        add_labels(root, mdir, state_ids=[manifest_ids(mdir)[0], outsider])
    assert Lake(root).read("labels").num_rows == 1  # nothing written


def test_add_missing_manifest(tmp_path: Path):
    with pytest.raises(LabelsError, match="no manifest"):
        add_labels(tmp_path, tmp_path / "nope")


@pytest.mark.parametrize("ext", ["parquet", "csv"])
def test_import_state_ids_reports_unknown(small, ext, tmp_path: Path):
    root, _ = small
    f = _write_ids(tmp_path / f"ids.{ext}", [f"L2@{T0}", f"L1@{T0 + 2 * S}", "ghost@1", "ghost@2"])
    s = import_labels(root, f, run_id="imp")
    assert (s.mode, s.requested, s.added, s.already_labeled) == ("state_ids", 2, 1, 1)
    assert (s.unknown, s.unknown_examples) == (2, ["ghost@1", "ghost@2"])
    assert labels_rows(root, "imp") == [
        {"state_id": f"L2@{T0}", "log_id": "L2", "timestamp_us": T0, "manifest_run_id": None, "source": "import"}]
    run = [r for r in Lake(root).read("runs").to_pylist() if r["run_id"] == "imp"][0]
    assert json.loads(run["counts"])["unknown"] == 2


def test_import_windows(small, tmp_path: Path):
    root, _ = small
    f = tmp_path / "windows.csv"
    # L2 [0 s, 5 s] covers L2@0 and L2@5 (ends included); L1 [0.5 s, 0.9 s] covers nothing;
    # 'Lx' is unknown; a reversed window is invalid
    f.write_text("log_id,start_us,end_us\n"
                 f"L2,{T0},{T0 + 5 * S}\n"
                 f"L1,{T0 + S // 2},{T0 + 9 * S // 10}\n"
                 f"Lx,{T0},{T0 + S}\n"
                 f"L1,{T0 + 5 * S},{T0}\n")
    s = import_labels(root, f, run_id="win")
    assert (s.mode, s.requested, s.added, s.unknown, s.unknown_examples) == ("windows", 2, 2, 1, ["Lx"])
    assert (s.counts["windows"], s.counts["invalid_windows"], s.counts["windows_without_states"]) == (4, 1, 2)
    assert labels_rows(root, "win") == [
        {"state_id": f"L2@{T0}", "log_id": "L2", "timestamp_us": T0, "manifest_run_id": None, "source": "import"},
        {"state_id": f"L2@{T0 + 5 * S}", "log_id": "L2", "timestamp_us": T0 + 5 * S, "manifest_run_id": None,
         "source": "import"},
    ]


@pytest.mark.parametrize("content,match", [
    ("foo,bar\n1,2\n", "expected 'state_id'"),
    ("log_id,start_us,end_us\nL1,abc,3\n", "integers"),
], ids=["no-known-columns", "text-times"])
def test_import_bad_files(small, tmp_path: Path, content, match):
    root, _ = small
    f = tmp_path / "bad.csv"
    f.write_text(content)
    with pytest.raises(LabelsError, match=match):
        import_labels(root, f)


def test_import_unsupported_extension(small, tmp_path: Path):
    root, _ = small
    (tmp_path / "x.xlsx").write_text("")
    with pytest.raises(LabelsError, match="unsupported"):
        import_labels(root, tmp_path / "x.xlsx")


@pytest.fixture
def foreign_manifest(tmp_path: Path) -> Path:
    """A manifest selected on ANOTHER lake (logs Z1, Z2: none of its states is in ``small``)."""
    other = tmp_path / "other"
    write_tagged_states(other, [tagged_state("Z1", 0, 1), tagged_state("Z1", 1, 2), tagged_state("Z2", 0, 3)])
    return Path(run_select(other, 2, 0.0, 1.0, seed=0, run_id="sel-other").manifest_dir)


@pytest.mark.parametrize("how", ["api", "cli"])
def test_add_a_manifest_of_another_lake_is_an_error(small, foreign_manifest: Path, how: str, capsys):
    root, _ = small
    before = Lake(root).read("labels").num_rows
    if how == "api":
        with pytest.raises(LabelsError, match=r"none of the 2 states of manifest .* is in the lake .*another lake"):
            add_labels(root, foreign_manifest, run_id="add-foreign")
    else:
        from curation.cli import main

        assert main(["labels", "add", "--lake", str(root), "--manifest", str(foreign_manifest), "--no-retag", "-q"]) == 1
        assert "none of the 2 states of manifest" in capsys.readouterr().err
    assert Lake(root).read("labels").num_rows == before  # nothing recorded
    assert not [r for r in Lake(root).read("runs").to_pylist() if r["command"] == "labels add"]


def test_add_a_manifest_whose_states_were_pruned_since_counts_them(small):
    """Two of the four manifest states are gone from the lake (pruned): the other two are recorded,
    the two are counted as unknown (summary and run record) and not recorded."""
    root, mdir = small
    ids = manifest_ids(mdir)
    gone = set(ids[:2])
    rows = [tagged_state("L1", 0, 1), tagged_state("L1", 1, 1), tagged_state("L1", 2, 2),
            tagged_state("L2", 0, 3), tagged_state("L2", 5, 4), tagged_state("L2", 6, 4)]
    write_tagged_states(root, [r for r in rows if r["state_id"] not in gone])
    s = add_labels(root, mdir, run_id="add-pruned")
    assert (s.added, s.unknown, sorted(s.unknown_examples)) == (2, 2, sorted(gone))
    assert [r["state_id"] for r in labels_rows(root, "add-pruned")] == ids[2:]
    run = [r for r in Lake(root).read("runs").to_pylist() if r["run_id"] == "add-pruned"][0]
    assert json.loads(run["counts"])["unknown"] == 2
