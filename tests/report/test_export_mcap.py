"""``curation export``: scenes CSV/JSON and MCAP cuts, on MCAP files written here with messages at known times."""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import pytest

pytest.importorskip("mcap", reason="the mcap package (pip install 'curation[mcap]') is needed to cut recordings")
from mcap.reader import make_reader
from mcap.writer import Writer

from curation.errors import CurationError, LakeError
from curation.export import SCENE_COLUMNS, cut_mcap, export_selection, recordings_by_log

POSE_SCHEMA = b'{"type":"object","properties":{"t":{"type":"integer"}}}'


def write_recording(path: Path, times_ns: list[int]) -> list[tuple[str, int, bytes]]:
    """An MCAP with messages at ``times_ns`` alternating between ``/pose`` (JSON, with a schema) and
    ``/raw`` (no schema); returns (topic, log_time, data) of every message written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    with path.open("wb") as f:
        w = Writer(f, chunk_size=256)  # small chunks: a cut has to read across several
        w.start(profile="", library="test")
        sid = w.register_schema("Pose", "jsonschema", POSE_SCHEMA)
        pose = w.register_channel("/pose", "json", sid, {"frame": "map"})
        raw = w.register_channel("/raw", "application/octet-stream", 0)
        for i, t in enumerate(times_ns):
            topic, ch = ("/pose", pose) if i % 2 == 0 else ("/raw", raw)
            data = json.dumps({"t": t}).encode() if topic == "/pose" else t.to_bytes(8, "little")
            w.add_message(ch, log_time=t, data=data, publish_time=t + 7, sequence=i)
            written.append((topic, t, data))
        w.finish()
    return written


def read_recording(path: Path) -> tuple[list[tuple[str, int, bytes]], dict[str, tuple[str, str, bytes]], dict]:
    """(topic, log_time, data) of each message in log-time order, topic → schema, and the metadata records."""
    with path.open("rb") as f:
        r = make_reader(f)
        msgs, schemas = [], {}
        for schema, channel, m in r.iter_messages():
            msgs.append((channel.topic, m.log_time, m.data))
            assert m.publish_time == m.log_time + 7
            schemas[channel.topic] = (schema.name, schema.encoding, schema.data) if schema else None
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return msgs, schemas, meta


T0 = 1_709_510_400_000_000_000  # ns
TIMES = [T0 + i * 100_000_000 for i in range(50)]  # 10 Hz for 5 s


@pytest.mark.parametrize("start,end", [
    (TIMES[10], TIMES[20]),  # both ends on a message: both kept
    (TIMES[10] + 1, TIMES[20] - 1),  # just inside: the end messages are not
    (TIMES[0] - 10**9, TIMES[-1] + 10**9),  # the whole recording
    (TIMES[-1] + 1, TIMES[-1] + 10**9),  # after the last message: an empty, valid file
    (TIMES[7], TIMES[7]),  # a single instant
], ids=["on-messages", "just-inside", "everything", "after-the-end", "one-instant"])
def test_cut_holds_exactly_the_messages_inside(tmp_path: Path, start: int, end: int) -> None:
    written = write_recording(tmp_path / "log.mcap", TIMES)
    n = cut_mcap(tmp_path / "log.mcap", tmp_path / "cut.mcap", start, end, metadata={"scene": "s1"})
    expected = [m for m in written if start <= m[1] <= end]
    msgs, schemas, meta = read_recording(tmp_path / "cut.mcap")
    assert n == len(expected)
    assert msgs == expected
    if any(t == "/pose" for t, _, _ in expected):
        assert schemas["/pose"] == ("Pose", "jsonschema", POSE_SCHEMA)
    if any(t == "/raw" for t, _, _ in expected):
        assert schemas["/raw"] is None
    assert meta == {"curation.scene": {"scene": "s1"}}
    assert not (tmp_path / "cut.mcap.tmp").exists()


def test_recordings_by_log(tmp_path: Path) -> None:
    write_recording(tmp_path / "rec" / "a" / "log-1.mcap", TIMES[:2])
    write_recording(tmp_path / "rec" / "log-2.mcap", TIMES[:2])
    found = recordings_by_log(tmp_path / "rec")
    assert {k: v.relative_to(tmp_path) for k, v in found.items()} == {
        "log-1": Path("rec/a/log-1.mcap"), "log-2": Path("rec/log-2.mcap")}
    write_recording(tmp_path / "rec" / "b" / "log-1.mcap", TIMES[:2])
    with pytest.raises(CurationError, match="two recordings for log 'log-1'"):
        recordings_by_log(tmp_path / "rec")
    with pytest.raises(CurationError, match="does not exist"):
        recordings_by_log(tmp_path / "nope")


def test_export_writes_scenes_and_cuts_each_scene(two_nights_lake: Path, tmp_path: Path) -> None:
    """Scenes CSV/JSON agree; every scene whose log has a recording gets an MCAP holding exactly
    its log's messages inside the scene; a log without a recording is counted, not an error."""
    first = export_selection(two_nights_lake, out=tmp_path / "plain")
    scenes = json.loads((tmp_path / "plain" / "scenes.json").read_text())
    assert first.scenes == len(scenes) > 1 and first.mcap_scenes == 0
    assert sum(s["states"] for s in scenes) == first.states
    logs = sorted({s["log_id"] for s in scenes})
    assert len(logs) > 1
    # a recording per log but the first, 10 Hz from 3 s before its first scene to 3 s after its last
    written: dict[str, list[tuple[str, int, bytes]]] = {}
    for log_id in logs[1:]:
        mine = [s for s in scenes if s["log_id"] == log_id]
        lo, hi = min(s["start_us"] for s in mine) * 1000 - 3 * 10**9, max(s["end_us"] for s in mine) * 1000 + 3 * 10**9
        written[log_id] = write_recording(tmp_path / "rec" / f"{log_id}.mcap", list(range(lo, hi + 1, 10**8)))

    s = export_selection(two_nights_lake, out=tmp_path / "out", recordings=tmp_path / "rec")
    assert s.missing_recordings == [logs[0]]
    scenes = json.loads((tmp_path / "out" / "scenes.json").read_text())
    cut = [sc for sc in scenes if sc["log_id"] != logs[0]]
    assert s.mcap_scenes == len(cut) and all(sc["mcap"] is None for sc in scenes if sc["log_id"] == logs[0])
    total = 0
    for sc in cut:
        assert sc["mcap"] == f"mcap/{sc['scene']}.mcap"
        msgs, _, meta = read_recording(tmp_path / "out" / sc["mcap"])
        lo, hi = sc["start_us"] * 1000, sc["end_us"] * 1000
        assert msgs == [m for m in written[sc["log_id"]] if lo <= m[1] <= hi]
        assert len(msgs) >= 2  # every scene spans at least one annotation window (several seconds)
        assert meta["curation.scene"]["log_id"] == sc["log_id"]
        assert meta["curation.scene"]["start_us"] == str(sc["start_us"])
        total += len(msgs)
    assert s.mcap_messages == total
    with (tmp_path / "out" / "scenes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == SCENE_COLUMNS
    assert [(r["scene"], int(r["start_us"]), int(r["end_us"]), r["reason"], r["mcap"]) for r in rows] == \
        [(sc["scene"], sc["start_us"], sc["end_us"], sc["reason"], sc["mcap"] or "") for sc in scenes]
    for sc in scenes:  # scenes of one log never overlap, and each holds its states' times
        assert sc["start_us"] < sc["end_us"]
    by_log: dict[str, list[dict]] = {}
    for sc in scenes:
        by_log.setdefault(sc["log_id"], []).append(sc)
    for mine in by_log.values():
        assert all(a["end_us"] < b["start_us"] for a, b in itertools.pairwise(mine))


def test_export_of_an_unknown_selection_is_an_error(two_nights_lake: Path, tmp_path: Path) -> None:
    with pytest.raises(LakeError, match="no manifest for selection 'nope'"):
        export_selection(two_nights_lake, run_id="nope", out=tmp_path / "x")
