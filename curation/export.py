"""``curation export``: a selection as the files annotation and data-extraction jobs take.

From one selection run's manifest (``<lake>/manifests/<run_id>/``) it writes, into ``out``
(default ``<lake>/exports/<run_id>/``):

- ``manifest.parquet`` / ``manifest.jsonl``: the selected states (a copy of the manifest's);
- ``scenes.csv`` / ``scenes.json``: one row per scene segment (``sql/select/scenes.sql``): the
  overlapping annotation windows of a log merged, with ``scene``, ``log_id``, ``vehicle_id``,
  ``start_us`` / ``end_us`` (UTC epoch µs, inclusive) and their ISO times, ``seconds``,
  ``states``, ``reason`` and ``cluster_id`` (of the scene's first pick) and every reason and
  cluster in it (JSON: lists, and the state ids; CSV: ``;``-joined);
- with ``recordings`` (a folder of the raw MCAP recordings, one per drive log, named
  ``<log_id>.mcap`` anywhere below it): ``mcap/<scene>.mcap``, each holding exactly the messages of
  its log whose log time lies in the scene (schemas, channels and message bytes as recorded), and
  a ``curation.scene`` metadata record saying where it was cut from.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import logging
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa

from curation.errors import CurationError, LakeError
from curation.lake import Lake, Location, join, location
from curation.select.stage import json_default, scenes_table, write_jsonl

log = logging.getLogger(__name__)

#: the columns of scenes.csv / scenes.json, in order
SCENE_COLUMNS: tuple[str, ...] = ("scene", "log_id", "vehicle_id", "start_us", "end_us", "start_utc", "end_utc",
                                  "seconds", "states", "reason", "cluster_id", "reasons", "cluster_ids", "mcap")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass
class ExportSummary:
    run_id: str
    out: str
    states: int = 0
    scenes: int = 0
    files: list[str] = field(default_factory=list)
    mcap_scenes: int = 0  # scenes cut out of a recording
    mcap_messages: int = 0
    missing_recordings: list[str] = field(default_factory=list)  # log ids with no <log_id>.mcap

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def export_selection(lake: Lake | str, run_id: str | None = None, out: Location | str | None = None,
                     recordings: Path | str | None = None) -> ExportSummary:
    """Write the manifest, scenes and (with ``recordings``) the cut MCAP files of selection ``run_id``
    (default: the newest selection) into ``out``."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    run_id = run_id or _newest_selection(lake)
    mdir = join(lake.manifests_dir, run_id)
    mfile = join(mdir, "manifest.parquet")
    if not lake.exists(mfile):
        raise LakeError(f"no manifest for selection {run_id!r}: {mfile} does not exist", lake=str(lake.root))
    manifest = lake.read_parquet(mfile)
    out_dir = location(out) if out is not None else lake.path("exports", run_id)
    lake.makedirs(out_dir)
    summary = ExportSummary(run_id=run_id, out=str(out_dir), states=manifest.num_rows)
    scenes = scene_rows(scenes_table(manifest))
    summary.scenes = len(scenes)

    lake.write_parquet(join(out_dir, "manifest.parquet"), manifest)
    write_jsonl(manifest, join(out_dir, "manifest.jsonl"), lake)
    summary.files += [str(join(out_dir, "manifest.parquet")), str(join(out_dir, "manifest.jsonl"))]

    if recordings is not None:
        cut_scenes(scenes, Path(recordings), Path(str(join(out_dir, "mcap"))), summary)

    lake.write_text(join(out_dir, "scenes.json"), json.dumps(scenes, indent=1, default=json_default) + "\n")
    lake.write_text(join(out_dir, "scenes.csv"), scenes_csv(scenes))
    summary.files += [str(join(out_dir, "scenes.json")), str(join(out_dir, "scenes.csv"))]
    log.info("export %s: %d states in %d scenes -> %s (%d cut from MCAP)", run_id, summary.states, summary.scenes,
             out_dir, summary.mcap_scenes)
    return summary


def scene_rows(t: pa.Table) -> list[dict[str, Any]]:
    """``sql/select/scenes.sql`` rows → the records of scenes.json (a stable ``scene`` name each)."""
    rows = []
    for r in t.to_pylist():
        rows.append({
            "scene": f"{_UNSAFE.sub('_', r['log_id'])}_{r['start_us']}_{r['end_us']}",
            "log_id": r["log_id"], "vehicle_id": r["vehicle_id"], "start_us": r["start_us"], "end_us": r["end_us"],
            "start_utc": _iso(r["start_us"]), "end_utc": _iso(r["end_us"]), "seconds": r["seconds"],
            "states": r["states"], "reason": r["reason"], "cluster_id": r["cluster_id"], "reasons": r["reasons"],
            "cluster_ids": r["cluster_ids"], "mcap": None, "state_ids": r["state_ids"]})
    return rows


def scenes_csv(scenes: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SCENE_COLUMNS)
    for s in scenes:
        w.writerow([";".join(str(v) for v in s[c]) if isinstance(s[c], list) else ("" if s[c] is None else s[c])
                    for c in SCENE_COLUMNS])
    return buf.getvalue()


# ---- MCAP ---------------------------------------------------------------------------------------------
def recordings_by_log(folder: Path) -> dict[str, Path]:
    """``<log_id>.mcap`` files anywhere below ``folder`` (a log id found twice is an error)."""
    if not folder.is_dir():
        raise CurationError(f"recordings folder {folder} does not exist")
    out: dict[str, Path] = {}
    for p in sorted(folder.rglob("*.mcap")):
        if p.stem in out:
            raise CurationError(f"two recordings for log {p.stem!r}: {out[p.stem]} and {p}")
        out[p.stem] = p
    return out


def cut_scenes(scenes: list[dict[str, Any]], recordings: Path, out_dir: Path, summary: ExportSummary) -> None:
    """One MCAP per scene whose log has a recording: its messages with ``start ≤ log time ≤ end``."""
    by_log = recordings_by_log(recordings)
    missing: set[str] = set()
    out_dir.mkdir(parents=True, exist_ok=True)
    for s in scenes:
        src = by_log.get(s["log_id"])
        if src is None:
            missing.add(s["log_id"])
            continue
        dst = out_dir / f"{s['scene']}.mcap"
        summary.mcap_messages += cut_mcap(src, dst, s["start_us"] * 1000, s["end_us"] * 1000,
                                          metadata={"log_id": s["log_id"], "scene": s["scene"],
                                                    "start_us": str(s["start_us"]), "end_us": str(s["end_us"]),
                                                    "reason": s["reason"], "cluster_id": str(s["cluster_id"]),
                                                    "source": src.name})
        s["mcap"] = f"mcap/{dst.name}"
        summary.mcap_scenes += 1
        summary.files.append(str(dst))
    summary.missing_recordings = sorted(missing)
    if missing:
        log.warning("no MCAP recording for %d log(s) (expected <log_id>.mcap under %s), e.g. %s", len(missing),
                    recordings, ", ".join(sorted(missing)[:3]))


def cut_mcap(src: Path, dst: Path, start_ns: int, end_ns: int, metadata: dict[str, str] | None = None) -> int:
    """Copy the messages of ``src`` with ``start_ns ≤ log_time ≤ end_ns`` into a new MCAP ``dst``
    (their schemas and channels re-registered as recorded); return how many were copied."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    n = 0
    tmp = dst.with_name(dst.name + ".tmp")
    with src.open("rb") as fin, tmp.open("wb") as fout:
        reader = make_reader(fin)
        profile = reader.get_header().profile
        writer = Writer(fout)
        writer.start(profile=profile, library="curation export")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(starting_at=start_ns, ending_at=end_ns):
            if channel.id not in channels:
                sid = 0
                if schema is not None:
                    if schema.id not in schemas:
                        schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schemas[schema.id]
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, sid,
                                                               dict(channel.metadata))
            writer.add_message(channels[channel.id], log_time=message.log_time, data=message.data,
                               publish_time=message.publish_time, sequence=message.sequence)
            n += 1
        if metadata:
            writer.add_metadata("curation.scene", metadata)
        writer.finish()
    tmp.replace(dst)
    return n


def _newest_selection(lake: Lake) -> str:
    sel = lake.read("selections", columns=["run_id"])
    if sel.num_rows == 0:
        raise LakeError(f"no selection in {lake.root}: run `curation select` (or the nightly job) first",
                        lake=str(lake.root), table="selections")
    return max(sel.column("run_id").to_pylist())


def _iso(us: int) -> str:
    return dt.datetime.fromtimestamp(us / 1e6, dt.UTC).isoformat(timespec="microseconds").replace("+00:00", "Z")
