"""The ``curation`` command line: a thin layer over the library (one error boundary).

Every command prints a short human summary on stdout, shows progress on long work
(stderr, only on a terminal) and, with ``--json``, prints one machine-readable summary line last.
Exit codes: 0 success, 1 failure, 2 bad usage or configuration (see ``curation.errors``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from curation import __version__
from curation.errors import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, CurationError

log = logging.getLogger("curation")

Handler = Callable[[argparse.Namespace], dict[str, Any]]


def _version_text() -> str:
    import pyarrow as pa

    from curation.runtime import allocator_tunables

    tunables = ":".join(f"{k}={v}" for k, v in allocator_tunables().items())
    return f"curation {__version__} (allocator: {tunables or 'defaults'}; arrow pool: {pa.default_memory_pool().backend_name})"


class _Version(argparse.Action):
    """``--version``, printed unwrapped (argparse's own action wraps long lines)."""

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> None:
        print(_version_text(), flush=True)
        parser.exit()


def _date(value: str) -> dt.date:
    try:
        return dt.date.fromisoformat(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a date (YYYY-MM-DD): {value!r}") from None


def _location(value: str) -> Any:
    """A path, or the URL of an object-store location (``s3://bucket/prefix``), kept as text."""
    from curation.lake import location

    try:
        return location(value)
    except CurationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _storage_option(value: str) -> tuple[str, str]:
    key, sep, val = value.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"a storage option is KEY=VALUE, got {value!r}")
    return key.strip(), val


def _positive_int(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {value!r}") from None
    if n <= 0:
        raise argparse.ArgumentTypeError(f"must be positive: {value!r}")
    return n


if TYPE_CHECKING:  # argparse's class is generic only to the type checker
    _Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]


def build_parser() -> argparse.ArgumentParser:
    """The ``curation`` parser: the options every command shares, then one sub-command per
    ``_add_*`` function below, in the order ``--help`` lists them."""
    common = _common_options()
    p = argparse.ArgumentParser(
        prog="curation",
        description="Nightly data-lake curation for autonomous-driving fleets.",
    )
    p.add_argument("--version", action=_Version, nargs=0, help="show the version, the allocator tunables and the Arrow memory pool in effect")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (_add_synth, _add_import, _add_states, _add_cluster, _add_tag, _add_select, _add_labels,
                _add_sql, _add_nightly, _add_retrain, _add_experiment, _add_report, _add_export, _add_demo):
        add(sub, common)
    return p


def _common_options() -> argparse.ArgumentParser:
    """The parent parser of every command: output, logging and object-store options."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--json", action="store_true", help="print one JSON summary line last")
    common.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    common.add_argument("-q", "--quiet", action="store_true", help="no progress bars or human summary")
    common.add_argument("-v", "--verbose", action="store_true", help="log stage milestones (counts, timings)")
    common.add_argument("--log-json", action="store_true", help="log as JSON lines (with the run id) on stderr")
    common.add_argument("--storage-option", type=_storage_option, action="append", dest="storage_options",
                        metavar="KEY=VALUE", help="object-store setting for an s3://, gs://, … lake, in deltalake's "
                        "spelling (e.g. AWS_ENDPOINT_URL=http://localhost:9000); repeatable; completes the environment")
    return common


def _add_synth(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("synth", parents=[common], help="generate a simulated fleet's drive logs")
    s.add_argument("--lake", required=True, type=_location,
                   help="lake folder or URL (s3://bucket/prefix; drive_logs/ is written there)")
    s.add_argument("--vehicles", type=_positive_int, default=8)
    s.add_argument("--days", type=_positive_int, default=1)
    s.add_argument("--start", type=_date, default=dt.date(2024, 1, 1), help="first date (YYYY-MM-DD)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--rows", type=_positive_int, default=None, help="approximate total rows (sizes the drives)")
    s.add_argument("--engine", choices=["builtin", "sumo"], default="builtin",
                   help="builtin simulator, or Eclipse SUMO on a road network (pip install 'curation[sumo]')")
    s.add_argument("--net", type=Path, default=None, help="with --engine sumo: a SUMO .net.xml (default: a generated grid)")
    s.add_argument("--hours-per-day", type=float, default=1.0, help="with --engine sumo: simulated hours per day")
    s.set_defaults(handler=cmd_synth)


def _add_import(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    """``curation import SOURCE``: one sub-command per source."""
    s = sub.add_parser("import", parents=[common],
                       help="turn nuScenes, Argoverse 2, SUMO output or any tracks file into drive logs")
    isub = s.add_subparsers(dest="import_source", required=True, metavar="SOURCE")
    for add in (_add_import_nuscenes, _add_import_argoverse2, _add_import_tracks, _add_import_sumo):
        add(isub, common)


def _add_import_nuscenes(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("nuscenes", parents=[common], help="nuScenes ego poses (+ CAN bus) → one log per scene")
    s.add_argument("--dataroot", required=True, type=Path)
    s.add_argument("--version", default="v1.0-trainval")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--scenes", nargs="+", default=None, help="scene names, tokens or numbers (default: all)")
    s.add_argument("--no-can", action="store_true", help="ignore the CAN bus expansion")
    s.add_argument("--splits", type=Path, default=None, help="JSON: split name -> scene names")
    s.add_argument("--agents", action="store_true",
                   help="the tracked agents (sample_annotation): one log per instance_token, instead of the ego poses")
    s.add_argument("--categories", nargs="+", default=None, metavar="PATTERN",
                   help="with --agents: category name patterns (default vehicle.*; '*' for all)")
    s.set_defaults(handler=cmd_import_nuscenes)


def _add_import_argoverse2(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("argoverse2", parents=[common],
                        help="Argoverse 2 motion-forecasting scenarios → one log per (scenario, track)")
    s.add_argument("paths", nargs="+", type=Path, help="scenario_*.parquet files or folders holding them")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--object-types", nargs="+", default=None, help="keep only these object types (e.g. vehicle bus)")
    s.add_argument("--date", type=_date, default=None,
                   help="place every scenario on this day (relative clocks) instead of its own timestamps")
    s.add_argument("--name", default=None, help="import name (a re-import under the same name replaces it)")
    s.set_defaults(handler=cmd_import_argoverse2)


def _add_import_tracks(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("tracks", parents=[common], help="any CSV / Parquet tracks file, columns mapped by name")
    s.add_argument("files", nargs="+", type=Path)
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--map", default=None, metavar="FIELD=COLUMN,...",
                   help="log_id=…,time=…,x=…,y=…[,yaw=…,speed=…,vx=…,vy=…,accel=…,yaw_rate=…,vehicle_id=…]")
    s.add_argument("--preset", choices=["highD", "INTERACTION", "NGSIM"], default=None,
                   help="a published layout (its mapping; --map entries override it)")
    s.add_argument("--time-unit", choices=["s", "ms", "us", "ns"], default=None)
    s.add_argument("--fps", type=float, default=None, help="the time column counts frames at this rate")
    s.add_argument("--units", choices=["m", "ft"], default=None, help="of x, y, speed, accel")
    s.add_argument("--latlon", action="store_true", help="x is longitude, y latitude (degrees): projected to metres")
    s.add_argument("--origin", default=None, metavar="LAT,LON", help="with --latlon: centre of the local frame")
    s.add_argument("--date", type=_date, default=None, help="relative clocks: the UTC day their zero is on")
    s.add_argument("--yaw-convention", default=None,
                   choices=["ccw-east-rad", "ccw-east-deg", "cw-north-deg", "cw-north-rad"])
    s.add_argument("--log-prefix", default=None, help="put before every log id ({stem} = the file's name)")
    s.add_argument("--keep", default=None, metavar="COL,...", help="further columns to carry along")
    s.add_argument("--name", default=None, help="import name (a re-import under the same name replaces it)")
    s.set_defaults(handler=cmd_import_tracks)


def _add_import_sumo(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("sumo", parents=[common], help="SUMO floating-car data (XML or CSV) → one log per vehicle trip")
    s.add_argument("--fcd", required=True, type=Path)
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--start", default=None, help="UTC time of simulation t=0 (ISO; default 2024-01-01T00:00:00Z)")
    s.add_argument("--prefix", default="", help="prefix for log ids")
    s.add_argument("--gap-s", type=float, default=5.0, help="a gap longer than this starts a new log")
    s.set_defaults(handler=cmd_import_sumo)


def _add_states(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    from curation.settings import add_arguments
    from curation.states.config import StatesConfig

    s = sub.add_parser("states", parents=[common], help="build trajectory-states from new partitions")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--date", type=_date, action="append", dest="dates", metavar="YYYY-MM-DD",
                   help="(re)build exactly this date partition; repeatable. Default: new or rewritten ones")
    add_arguments(s, StatesConfig)
    s.add_argument("--threads", type=_positive_int, default=None,
                   help="parallel pipelines (default: all cores, or the Ray cluster's CPUs)")
    s.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="run the pipelines in threads (local) or as Ray tasks (ray; RAY_ADDRESS selects the cluster)")
    s.add_argument("--prune", action="store_true",
                   help="remove curated states whose drive-log input is gone (default: keep and count them)")
    s.set_defaults(handler=cmd_states)


def _add_cluster(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    from curation.nightly.config import ClusterSection
    from curation.settings import add_arguments

    s = sub.add_parser("cluster", parents=[common], help="cluster the trajectory-states (UPGMA cut at tau)")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--full", action="store_true", help="rebuild the summary from every date instead of absorbing "
                   "the new ones")
    add_arguments(s, ClusterSection)
    s.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="absorb the new states and run the linkage's components in this process (local) or as Ray "
                        "tasks (ray; RAY_ADDRESS selects the cluster)")
    s.set_defaults(handler=cmd_cluster)


def _add_tag(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("tag", parents=[common], help="recompute the novelty tags (after labels changed)")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--typicality", action="store_true",
                   help="also recompute typicality (it depends on the states only, and is computed by `cluster`)")
    s.set_defaults(handler=cmd_tag)


def _add_select(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    from curation.select.algorithm import SelectConfig
    from curation.settings import add_arguments

    s = sub.add_parser("select", parents=[common],
                       help="select states to annotate under a budget (the paper's Algorithm 1)")
    s.add_argument("--lake", required=True, type=_location)
    add_arguments(s, SelectConfig, required=("budget", "alpha", "beta"))
    s.set_defaults(handler=cmd_select)


def _add_labels(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    """``curation labels add`` and ``curation labels import``."""
    s = sub.add_parser("labels", parents=[common], help="record annotations that came back")
    lsub = s.add_subparsers(dest="labels_command", required=True, metavar="ACTION")
    a = lsub.add_parser("add", parents=[common], help="a manifest (or part of it) was annotated")
    a.add_argument("--lake", required=True, type=_location)
    a.add_argument("--manifest", required=True, type=_location, help="manifest folder or its manifest.parquet")
    a.add_argument("--states", type=_location, default=None,
                   help="Parquet/CSV/JSONL of the state_ids returned (default: the whole manifest)")
    a.add_argument("--no-retag", action="store_true", help="do not recompute the novelty tags afterwards")
    a.set_defaults(handler=cmd_labels_add)
    i = lsub.add_parser("import", parents=[common], help="labels produced elsewhere (state ids or log windows)")
    i.add_argument("--lake", required=True, type=_location)
    i.add_argument("path", type=_location, help="Parquet/CSV with state_id, or log_id + start_us + end_us")
    i.add_argument("--no-retag", action="store_true", help="do not recompute the novelty tags afterwards")
    i.set_defaults(handler=cmd_labels_import)


def _add_sql(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("sql", parents=[common], help="query the lake's tables with DuckDB")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("query", nargs="?", help="one SQL query; without it, an interactive session")
    s.add_argument("--format", choices=["table", "csv", "json"], default="table")
    s.add_argument("--max-rows", type=int, default=40, help="rows shown in table format")
    s.add_argument("--allow-write", action="store_true",
                   help="let the session read and write files anywhere (COPY … TO for exports, ATTACH); "
                        "without it the session is read-only and reads files under the lake only")
    s.set_defaults(handler=cmd_sql)


def _add_nightly(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("nightly", parents=[common], help="the nightly job: states → cluster → tags → select")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--date", type=_date, default=None, help="only consider this drive-log date partition")
    s.add_argument("--config", type=Path, default=None, help="TOML config (see jobs/nightly.toml)")
    s.set_defaults(handler=cmd_nightly)


def _add_retrain(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("retrain", parents=[common], help="train the predictor on the labeled pool and evaluate it")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--manifest", type=_location, default=None, help="the manifest whose labels triggered this run")
    s.add_argument("--command", default=None,
                   help="your own training command; placeholders {train_manifest}, {test_manifest}, {output_dir}")
    s.add_argument("--epochs", type=_positive_int, default=30)
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(handler=cmd_retrain)


def _add_experiment(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("experiment", parents=[common], help="active learning vs random at equal annotation cost")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--quick", action="store_true", help="a reduced sweep that runs in a few minutes")
    s.add_argument("--out", type=_location, default=None,
                   help="local output folder (default: <lake>/experiments/<run>; required for a lake on object storage)")
    s.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="selection and training seeds (default 0 … 9; with --quick 0 1)")
    s.add_argument("--workers", type=_positive_int, default=2)
    s.add_argument("--model", choices=["mlp", "knn"], default="mlp",
                   help="mlp: the reference predictor (default); knn: the 10-nearest-neighbour predictor")
    s.add_argument("--command", dest="train_command", default=None,
                   help="your own training and evaluation, run once per pool instead of --model, as "
                        "`curation retrain --command`: '... {train_manifest} {test_manifest} {output_dir}'")
    s.add_argument("--split", choices=["auto", "official", "hash"], default="auto",
                   help="auto: the dataset's official split where the import recorded one, else the log-hash "
                        "split (default); official: require it; hash: the log-hash split")
    s.set_defaults(handler=cmd_experiment)


def _add_report(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("report", parents=[common], help="write the HTML report of a run")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--run", default=None, help="run id (default: the latest run)")
    s.add_argument("--out", type=_location, default=None, help="output file (default: <lake>/reports/<run>/report.html)")
    s.add_argument("--map-states", type=_positive_int, default=None,
                   help="states drawn on the map (a uniform sample; default 25,000)")
    s.add_argument("--seed", type=int, default=0, help="seed of what the page samples")
    s.set_defaults(handler=cmd_report)


def _add_export(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("export", parents=[common],
                       help="a selection as scenes (CSV/JSON) and MCAP cuts for annotation and extraction jobs")
    s.add_argument("--lake", required=True, type=_location)
    s.add_argument("--run", default=None, help="the selection run (default: the newest)")
    s.add_argument("--out", type=_location, default=None, help="output folder (default: <lake>/exports/<run>)")
    s.add_argument("--mcap", type=Path, default=None, metavar="DIR",
                   help="folder of the raw recordings, <log_id>.mcap: cut one MCAP per scene into <out>/mcap/")
    s.set_defaults(handler=cmd_export)


def _add_demo(sub: _Subparsers, common: argparse.ArgumentParser) -> None:
    s = sub.add_parser("demo", parents=[common], help="generate a demo lake and run the job on it")
    s.add_argument("--lake", type=_location, default=Path("demo-lake"))
    s.add_argument("--vehicles", type=_positive_int, default=8)
    s.add_argument("--days", type=_positive_int, default=2)
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(handler=cmd_demo)


# ---- commands ------------------------------------------------------------------------------------
def cmd_synth(args: argparse.Namespace) -> dict[str, Any]:
    from curation.progress import rich_progress
    from curation.synth import SynthConfig, synthesize

    if args.engine == "sumo":
        return _synth_sumo(args)
    try:
        cfg = SynthConfig(vehicles=args.vehicles, days=args.days, start=args.start, seed=args.seed,
                          rows_target=args.rows)
    except ValueError as exc:
        raise _usage(str(exc)) from exc
    with rich_progress(not args.quiet) as progress:
        s = synthesize(args.lake, cfg, progress=progress)
    out = {
        "lake": args.lake.url,
        "rows": s.rows,
        "logs": s.logs,
        "vehicles": s.vehicles,
        "dates": s.dates,
        "files": s.files,
        "seconds": round(s.seconds, 3),
    }
    _say(args, f"wrote {s.rows:,} rows in {s.logs} logs of {s.vehicles} vehicles over {s.dates} day(s) "
               f"to {args.lake.drive_logs} ({s.files} files, {s.seconds:.1f} s)")
    return out


def _import_summary(args: argparse.Namespace, s: Any) -> dict[str, Any]:
    _say(args, f"imported {s.rows:,} rows in {s.logs:,} logs to {args.lake.drive_logs} "
               f"({len(s.files)} files, {len(s.dates)} date(s), {s.seconds:.1f} s)")
    if s.skipped:
        _say(args, "skipped: " + ", ".join(f"{k}={v}" for k, v in s.skipped.items()))
    summary: dict[str, Any] = s.to_dict()
    return summary


def cmd_import_nuscenes(args: argparse.Namespace) -> dict[str, Any]:
    from curation.importers import import_nuscenes, import_nuscenes_agents
    from curation.progress import rich_progress

    if args.agents:
        if args.scenes or args.no_can:
            raise _usage("--scenes and --no-can apply to the ego-pose import, not to --agents")
        cats = None if args.categories == ["*"] else (args.categories or ["vehicle.*"])
        with rich_progress(not args.quiet) as progress:
            s = import_nuscenes_agents(args.dataroot, args.version, lake=args.lake, categories=cats,
                                       progress=progress, split_scenes=args.splits)
        out = _import_summary(args, s)
        split = s.notes.get("prediction_split")
        if isinstance(split, dict):
            _say(args, f"prediction split: {split['instances_by_split']} -> {split['file']}")
        elif split:
            _say(args, f"prediction split: {split}")
        return out
    if args.categories:
        raise _usage("--categories applies to --agents")
    with rich_progress(not args.quiet) as progress:
        s = import_nuscenes(args.dataroot, args.version, lake=args.lake, scenes=args.scenes, use_can=not args.no_can,
                            progress=progress, split_scenes=args.splits)
    return _import_summary(args, s)


def cmd_import_argoverse2(args: argparse.Namespace) -> dict[str, Any]:
    from curation.importers import import_argoverse2
    from curation.progress import rich_progress

    with rich_progress(not args.quiet) as progress:
        s = import_argoverse2(args.paths, args.lake, object_types=args.object_types, date=args.date, name=args.name,
                              progress=progress)
    return _import_summary(args, s)


def cmd_import_tracks(args: argparse.Namespace) -> dict[str, Any]:
    from dataclasses import replace

    from curation.importers import PRESETS, TrackMapping, import_tracks, parse_map
    from curation.progress import rich_progress

    try:
        given = parse_map(args.map) if args.map else {}
        kw: dict[str, Any] = {}
        for k in ("time_unit", "fps", "units", "date", "yaw_convention", "log_prefix"):
            if getattr(args, k) is not None:
                kw[k] = getattr(args, k)
        if args.latlon:
            kw["latlon"] = True
        if args.origin is not None:
            lat, _, lon = args.origin.partition(",")
            kw["origin"] = (float(lat), float(lon))
        if args.keep is not None:
            kw["keep"] = tuple(c.strip() for c in args.keep.split(",") if c.strip())
        if args.preset is not None:
            base = PRESETS[args.preset]
            cols = dict(base.columns) | given
            exprs = {k: v for k, v in base.exprs.items() if k not in given}
            mapping = replace(base, columns=cols, exprs=exprs, **kw)
        else:
            if not given:
                raise ValueError("give --map log_id=…,time=…,x=…,y=… (or a --preset)")
            mapping = TrackMapping(columns=given, **kw)
    except ValueError as exc:
        raise _usage(str(exc)) from exc
    with rich_progress(not args.quiet) as progress:
        s = import_tracks(args.files, args.lake, mapping, name=args.name, progress=progress)
    out = _import_summary(args, s)
    if "heading" in s.notes:
        _say(args, f"heading: {s.notes['heading']} ({s.notes['heading_derived_rows']:,} rows; "
                   f"{s.notes['heading_unknown_logs']} logs never move: yaw 0)")
    if "projection" in s.notes:
        _say(args, f"lat/lon projected: {s.notes['projection']['crs']}, origin {s.notes['projection']['origin_lat_lon']}")
    if "units" in s.notes:
        _say(args, s.notes["units"])
    return out


def cmd_import_sumo(args: argparse.Namespace) -> dict[str, Any]:
    from curation.importers import import_sumo
    from curation.progress import rich_progress

    kw: dict[str, Any] = {} if args.start is None else {"start": args.start}
    with rich_progress(not args.quiet) as progress:
        s = import_sumo(args.fcd, args.lake, vehicle_prefix=args.prefix, progress=progress, gap_s=args.gap_s, **kw)
    return _import_summary(args, s)


def _synth_sumo(args: argparse.Namespace) -> dict[str, Any]:
    import tempfile

    from curation.progress import rich_progress
    from curation.synth.sumo_engine import example_network, simulate_sumo

    if args.rows is not None:
        raise _usage("--rows applies to the builtin engine; with --engine sumo use --vehicles and --hours-per-day")
    with tempfile.TemporaryDirectory(prefix="curation-sumo-") as tmp:
        net = args.net or example_network(Path(tmp) / "grid.net.xml", seed=args.seed)
        with rich_progress(not args.quiet) as progress:
            s = simulate_sumo(args.lake, net, vehicles=args.vehicles, days=args.days, start=args.start,
                              seed=args.seed, hours_per_day=args.hours_per_day, progress=progress)
    _say(args, f"simulated with SUMO on {net if args.net else 'a generated grid'}: {s.rows:,} rows in {s.logs:,} logs "
               f"over {len(s.dates)} day(s) ({s.seconds:.1f} s)")
    return s.to_dict()


def cmd_states(args: argparse.Namespace) -> dict[str, Any]:
    from curation.progress import rich_progress
    from curation.settings import from_args
    from curation.states import StatesConfig, run_states

    cfg = from_args(StatesConfig, args)
    with rich_progress(not args.quiet) as progress:
        from curation.backends import check_backend

        s = run_states(args.lake, args.dates, cfg, threads=args.threads, progress=progress,
                       backend=check_backend(args.backend), prune=args.prune)
    d = s.to_dict()
    if s.nothing_new:
        _say(args, f"nothing new: {len(s.skipped_dates)} partition(s) already consumed")
    else:
        c = s.counts
        _say(args, f"built {c.get('states', 0):,} trajectory-states from {c.get('rows_read', 0):,} rows "
                   f"({c.get('logs', 0)} logs, {len(s.dates)} date(s)) in {s.timings['total_s']:.1f} s")
        _say_bad_input(args, c.get("rows_quarantined", {}), c.get("files_skipped", {}))
        if c.get("gaps"):
            _say(args, f"{c['gaps']} gap(s) longer than {cfg.max_gap_s} s ({c['gap_seconds']:.0f} s of log) not bridged")
        _say(args, f"table: {args.lake.table_path('trajectory_states')} (version {s.table_version})")
    for w in s.warnings:
        _say(args, f"warning: {w}")
    return d


def cmd_cluster(args: argparse.Namespace) -> dict[str, Any]:
    from curation.cluster import DistanceWeights
    from curation.cluster.stage import run_cluster
    from curation.progress import rich_progress
    from curation.runtime import reuse_freed_memory

    from curation.backends import check_backend
    from curation.nightly.config import ClusterSection
    from curation.settings import from_args

    sec = from_args(ClusterSection, args)   # validated before the stage starts
    weights = DistanceWeights(k_a=sec.k_a, k_v=sec.k_v, k_h=sec.k_h)
    cfg = sec.stream_config()
    backend = check_backend(args.backend)
    with rich_progress(not args.quiet) as progress, reuse_freed_memory():
        s = run_cluster(args.lake, weights=weights, full=args.full, config=cfg, progress=progress,
                        backend=backend)
    c = s.counts
    if s.mode == "nothing_new":
        _say(args, f"nothing new: all {c['states']:,} states are already clustered ({c['clusters']:,} clusters)")
    else:
        _say(args, f"{s.mode} ({s.reason}): {c['new_states']:,} new states; {c['states']:,} states in "
                   f"{c['micro_clusters']:,} micro-clusters -> {c['clusters']:,} clusters, {c['singletons']:,} "
                   f"singletons, largest {c['largest_cluster']:,}, in {s.timings['total_s']:.1f} s")
        _say(args, resolution_line(c))
    return s.to_dict()


def resolution_line(c: dict[str, Any]) -> str:
    """How exact a clustering run was, from its counts."""
    if c.get("exact"):
        return "exact: average linkage over one micro-cluster per distinct state is exact UPGMA"
    return (f"approximate: {c.get('resolution')}; measured agreement with exact UPGMA: "
            "docs/benchmarks/streaming.md")


def cmd_tag(args: argparse.Namespace) -> dict[str, Any]:
    from curation.tag import run_tag

    s = run_tag(args.lake, with_typicality=args.typicality)
    c = s.counts
    _say(args, f"tagged {c['states']:,} states: {c['novel_states']:,} novel ({c['novel_clusters']:,} novel clusters, "
               f"{c['novel_singletons']:,} novel singletons), {c['familiar_clusters']:,} familiar clusters, "
               f"{c['labeled_states']:,} labeled; {c['micro_clusters']:,} micro-clusters "
               f"{'rewritten' if c['rewritten'] else 'unchanged'} "
               f"in {s.timings['total_s']:.1f} s")
    return s.to_dict()


def cmd_select(args: argparse.Namespace) -> dict[str, Any]:
    from curation.select import run_select
    from curation.select.algorithm import SelectConfig
    from curation.settings import from_args

    cfg = from_args(SelectConfig, args)  # validated before the stage starts
    s = run_select(args.lake, budget=cfg.budget, alpha=cfg.alpha, beta=cfg.beta, seed=cfg.seed)
    c = s.counts
    by = ", ".join(f"{k}={c.get(k, 0):,}" for k in ("novel_cluster", "novel_singleton", "familiar", "random_fill"))
    _say(args, f"selected {c.get('selected', 0):,} of {c.get('unlabeled', 0):,} unlabeled states ({by})")
    _say(args, f"{s.segments:,} scene segments, {s.segment_seconds / 3600:.1f} h of log to annotate")
    _say(args, f"manifest: {s.manifest_dir}")
    return s.to_dict()


def _retag(args: argparse.Namespace, out: dict[str, Any]) -> dict[str, Any]:
    if args.no_retag:
        return out
    from curation.tag import run_tag

    t = run_tag(args.lake)
    _say(args, f"tags updated: {t.counts['novel_states']:,} novel states, {t.counts['familiar_clusters']:,} "
               f"familiar clusters")
    return out | {"tag": t.to_dict()}


def cmd_labels_add(args: argparse.Namespace) -> dict[str, Any]:
    from curation.labels import add_labels

    s = add_labels(args.lake, args.manifest, state_ids=args.states)
    msg = f"labeled {s.added:,} states from {s.path} ({s.already_labeled:,} already labeled"
    if s.unknown:
        msg += f"; {s.unknown:,} not in the lake, not recorded, e.g. {', '.join(s.unknown_examples[:3])}"
    _say(args, msg + ")")
    return _retag(args, s.to_dict())


def cmd_labels_import(args: argparse.Namespace) -> dict[str, Any]:
    from curation.labels import import_labels

    s = import_labels(args.lake, args.path)
    msg = f"imported {s.added:,} labels from {s.path} ({s.already_labeled:,} already labeled"
    if s.unknown:
        msg += f", {s.unknown:,} unknown, e.g. {', '.join(map(str, s.unknown_examples[:3]))}"
    _say(args, msg + ")")
    return _retag(args, s.to_dict())


def cmd_nightly(args: argparse.Namespace) -> dict[str, Any]:
    from curation.nightly import load_config, run_nightly
    from curation.progress import rich_progress

    cfg = load_config(args.config)
    with rich_progress(not args.quiet) as progress:
        s = run_nightly(args.lake, date=args.date, config=cfg, progress=progress)
    st = s.steps
    if s.nothing_new:
        _say(args, "nothing new: no new or rewritten partitions, nothing to cluster or select")
    else:
        if "states" in st:
            _say(args, f"states: {st['states']['states']:,} built from {len(st['states']['dates'])} partition(s)")
            _say_bad_input(args, st["states"]["quarantined"], st["states"]["files_skipped"],
                           st["states"].get("warnings", ()))
        if st.get("cluster", {}).get("mode") == "no_states":
            _say(args, "cluster, select: skipped, the lake has no trajectory-states yet (see the quarantine table)")
        elif "cluster" in st:
            _say(args, f"cluster ({st['cluster']['mode']}): {st['cluster']['clusters']:,} clusters")
        if "select" in st:
            _say(args, f"select: {st['select']['selected']:,} states -> {st['select']['manifest']}")
    return s.to_dict() | {"_exit_code": s.exit_code}


def _say_bad_input(args: argparse.Namespace, quarantined: dict[str, int], files_skipped: dict[str, int],
                   warnings: Sequence[str] = ()) -> None:
    """The quarantine counts of a states run on one line (nothing when clean), then its warnings
    (curated states kept or pruned because their input is gone, orphaned labels)."""
    if quarantined or files_skipped:
        both = {**quarantined, **{f"file:{k}": v for k, v in files_skipped.items()}}
        _say(args, "quarantined: " + ", ".join(f"{k}={v}" for k, v in both.items()) + "  (see the quarantine table)")
    for w in warnings:
        _say(args, f"warning: {w}")


def cmd_retrain(args: argparse.Namespace) -> dict[str, Any]:
    from curation.retrain import run_retrain

    s = run_retrain(args.lake, manifest=args.manifest, epochs=args.epochs, seed=args.seed, command=args.command)
    _say(args, f"trained on {s.pool_size:,} labeled states, evaluated on {s.test_states:,} test states "
               f"({s.test_logs} logs)")
    for model, m in s.metrics.items():
        _say(args, f"  {model:>18}: " + ", ".join(f"{k} {m[k]:.3f}" for k in ("minADE_1", "minADE_5", "minADE_10",
                                                                            "minFDE_1", "MissRate_2_5") if k in m))
    if s.model_dir:
        _say(args, f"model: {s.model_dir}")
    return s.to_dict()


def cmd_experiment(args: argparse.Namespace) -> dict[str, Any]:
    from curation.experiment import run_experiment
    from curation.lake import is_url
    from curation.progress import rich_progress

    if is_url(args.out) or (args.out is None and not args.lake.local):
        # the experiment writes its CSV, tables and figures with local file operations
        raise _usage(f"the experiment writes to a local folder: give --out DIR (the lake {args.lake.url} "
                     "is on object storage)" if args.out is None else f"--out must be a local folder, got {args.out}")
    with rich_progress(not args.quiet) as progress:
        r = run_experiment(args.lake, quick=args.quick, seeds=tuple(args.seeds) if args.seeds else None,
                           out_dir=args.out, workers=args.workers, model=args.model, command=args.train_command,
                           split=args.split, progress=progress)
    for name, path in r.files.items():
        _say(args, f"{name}: {path}")
    return {"files": {k: str(v) for k, v in r.files.items()}, "info": r.info}


def cmd_report(args: argparse.Namespace) -> dict[str, Any]:
    from curation.report import ReportConfig, build_report

    cfg = ReportConfig(seed=args.seed, **({"map_states": args.map_states} if args.map_states else {}))
    path = build_report(args.lake, run_id=args.run, out=args.out, config=cfg)
    _say(args, f"report: {path}")
    return {"report": str(path)}


def cmd_export(args: argparse.Namespace) -> dict[str, Any]:
    from curation.export import export_selection

    s = export_selection(args.lake, run_id=args.run, out=args.out, recordings=args.mcap)
    _say(args, f"export {s.run_id}: {s.states:,} states in {s.scenes:,} scenes -> {s.out}")
    if args.mcap is not None:
        _say(args, f"  mcap: {s.mcap_scenes:,} scene file(s), {s.mcap_messages:,} messages"
                   + (f"; no recording for {len(s.missing_recordings)} log(s)" if s.missing_recordings else ""))
    return s.to_dict()


def cmd_sql(args: argparse.Namespace) -> dict[str, Any]:
    from curation.shell import connect_lake, interactive, run_query

    con, names = connect_lake(args.lake, allow_write=args.allow_write)
    if args.query is None:
        interactive(con, names, args.lake)
        return {"tables": names}
    t0 = time.perf_counter()
    rows = run_query(con, args.query, fmt=args.format, max_rows=args.max_rows, out=sys.stdout)
    return {"rows": rows, "seconds": round(time.perf_counter() - t0, 4), "tables": names}


def cmd_demo(args: argparse.Namespace) -> dict[str, Any]:
    from curation.nightly import NightlyConfig, run_nightly
    from curation.select.algorithm import SelectConfig
    from curation.progress import rich_progress
    from curation.report import build_report
    from curation.synth import SynthConfig, synthesize

    lake = args.lake
    out: dict[str, Any] = {"lake": lake.url}
    with rich_progress(not args.quiet) as progress:
        if not lake.isdir(lake.drive_logs):
            s = synthesize(lake, SynthConfig(vehicles=args.vehicles, days=args.days, seed=args.seed), progress=progress)
            _say(args, f"simulated {s.vehicles} vehicles × {s.dates} day(s): {s.rows:,} rows in {s.logs} logs "
                       f"({s.seconds:.1f} s) -> {lake.drive_logs}")
            out["synth"] = {"rows": s.rows, "logs": s.logs}
        else:
            _say(args, f"using the drive logs already in {lake.drive_logs}")
        _say(args, "running the nightly job (states -> clusters and tags -> selection -> manifest) ...")
        n = run_nightly(lake, config=NightlyConfig(select=SelectConfig(budget=1000, alpha=0.5, beta=0.4)),
                        progress=progress)
    st = n.steps
    if n.nothing_new:
        _say(args, "nothing new: every partition was already processed (delete the lake folder to start over)")
    if "states" in st and st["states"]["dates"]:
        _say(args, f"  states:  {st['states']['states']:,} trajectory-states from {len(st['states']['dates'])} "
                   f"date partition(s) ({n.timings.get('states_s', 0):.1f} s)")
    if "cluster" in st and st["cluster"]["mode"] != "nothing_new":
        _say(args, f"  cluster: {st['cluster']['clusters']:,} clusters ({st['cluster']['mode']}, "
                   f"{n.timings.get('cluster_s', 0):.1f} s)")
    if "select" in st:
        _say(args, f"  select:  {st['select']['selected']:,} states to annotate -> {st['select']['manifest']}")
    report = build_report(lake, run_id=n.run_id if not n.nothing_new else None)
    _say(args, f"  report:  {report}")
    out["nightly"] = n.to_dict()
    out["report"] = str(report)
    _say(args, "")
    _say(args, "try:")
    _say(args, f"  curation sql --lake {lake.url} \"SELECT * FROM novelty_over_time ORDER BY date\"")
    _say(args, f"  curation sql --lake {lake.url} \"SELECT cluster_id, size, labeled_share FROM cluster_summary "
               "ORDER BY size DESC LIMIT 10\"")
    _say(args, f"  curation sql --lake {lake.url} \"SELECT reason, count(*) FROM selections GROUP BY reason\"")
    return out


# ---- plumbing ------------------------------------------------------------------------------------
class _UsageError(CurationError):
    exit_code = EXIT_USAGE


def _usage(msg: str) -> _UsageError:
    return _UsageError(msg)


def _open_lake(args: argparse.Namespace) -> None:
    """``--lake`` (a folder or a URL) and the ``--storage-option`` flags become one Lake."""
    options = dict(getattr(args, "storage_options", None) or [])
    if getattr(args, "lake", None) is None:
        if options:
            raise _usage("--storage-option applies to commands with --lake")
        return
    from curation.lake import Lake, is_url

    if options and not is_url(args.lake):
        log.warning("--storage-option is ignored: %s is a local lake", args.lake)
    args.lake = Lake(args.lake, options)


def _say(args: argparse.Namespace, text: str) -> None:
    if not args.quiet:
        print(text, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from curation.logs import configure

    # the nightly job logs its milestones by default (schedulers keep them); other commands on -v
    chatty = args.verbose or args.log_json or args.command == "nightly"
    level = logging.DEBUG if args.debug else logging.INFO if chatty else logging.WARNING
    configure(level, json_lines=args.log_json)
    if not args.debug:
        # deltalake's Rust core prints a backtrace with its panics and appends one to its errors when
        # RUST_BACKTRACE is set: users get the one-line error, --debug keeps the environment's choice
        os.environ["RUST_BACKTRACE"] = "0"
    handler: Handler = args.handler
    try:
        _open_lake(args)
        summary = handler(args)
    except CurationError as exc:
        if args.debug:
            raise
        _error(f"{exc}")
        _json_line(args, {"command": args.command, "status": "error", "error": str(exc)})
        return exc.exit_code
    except KeyboardInterrupt:
        _error("interrupted")
        return EXIT_FAILURE
    except BaseException as exc:  # the single error boundary: one line, non-zero exit
        # (BaseException: a panic of a Rust extension arrives as pyo3's PanicException)
        if args.debug or not isinstance(exc, Exception) and type(exc).__name__ != "PanicException":
            raise
        _error(f"{type(exc).__name__}: {exc} (rerun with --debug for the traceback)")
        _json_line(args, {"command": args.command, "status": "error", "error": f"{type(exc).__name__}: {exc}"})
        return EXIT_FAILURE
    code = int(summary.pop("_exit_code", EXIT_OK))
    _json_line(args, {"command": args.command, "status": "ok" if code == EXIT_OK else "nothing_new", **summary})
    return code


def _error(msg: str) -> None:
    red = sys.stderr.isatty()
    line = msg.splitlines()[0] if msg else "error"
    print(("\x1b[31merror:\x1b[0m " if red else "error: ") + line, file=sys.stderr, flush=True)


def _json_line(args: argparse.Namespace, obj: dict[str, Any]) -> None:
    if args.json:
        print(json.dumps(obj, default=str, sort_keys=True), flush=True)


def entry() -> int:
    """The ``curation`` console script: restarts once with the tuned allocator (``curation.runtime``),
    then runs :func:`main` on the process's arguments."""
    from curation.runtime import reexec_with_tuned_allocator

    reexec_with_tuned_allocator()
    return main()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(entry())
