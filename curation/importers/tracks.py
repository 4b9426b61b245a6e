"""Any tracks file → drive logs: CSV or Parquet with one row per (track, time), columns mapped by name.

What highD, INTERACTION, NGSIM, CommonRoad exports and fleet GPS / CAN dumps look like. A
:class:`TrackMapping` names the input columns of each drive-log field; the rows are converted
(time unit, feet, lat/lon projected to a local metric frame, heading conventions), derived where
absent (heading from the motion, speed from velocity components) and written by
:func:`curation.importers._stream.write_tracks` (streaming, idempotent, quarantine as
``curation states``). Presets (:data:`PRESETS`) hold the published layouts of highD, INTERACTION
and NGSIM; see ``docs/importers/tracks.md``.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa

from curation.lake import Lake
from curation.progress import ProgressFn
from curation.sqlfiles import quote_ident

from ._common import ImporterError, ImportSummary, safe_name
from ._stream import Query, StreamOptions, write_tracks

__all__ = ["TrackMapping", "PRESETS", "parse_map", "import_tracks", "FILE_PREFIX", "TIME_UNITS"]

FILE_PREFIX = "tracks-"
FT = 0.3048
#: seconds per unit of the time column
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
FIELDS = ("log_id", "time", "x", "y", "yaw", "speed", "vx", "vy", "accel", "yaw_rate", "vehicle_id")
YAW_CONVENTIONS = ("ccw-east-rad", "ccw-east-deg", "cw-north-deg", "cw-north-rad")


@dataclass(frozen=True)
class TrackMapping:
    """Which input columns make which drive-log field, and how to read them.

    columns: field → input column (``log_id`` may join several with ``+``: ``Location+Vehicle_ID``);
    required: log_id, time, x, y; optional: yaw, speed, or vx + vy (speed = their norm), accel,
    yaw_rate, vehicle_id. time_unit: s / ms / us / ns, of epoch time, or of time since ``date``
    (relative clocks) when ``date`` is given; fps: the time column counts frames at this rate
    instead. units: m or ft (x, y, speed, accel). latlon: x is longitude, y latitude (degrees),
    projected to a transverse Mercator frame centred on ``origin`` (lat, lon; default the first
    row). yaw_convention: of the yaw column. log_prefix: put before every log id; ``{stem}`` is the
    input file's name without suffix (ids that restart per recording). keep: further columns carried
    along as extra columns. Presets also set ``exprs``: field → SQL over quoted input columns.
    """

    columns: Mapping[str, str]
    time_unit: str = "s"
    fps: float | None = None
    units: str = "m"
    latlon: bool = False
    origin: tuple[float, float] | None = None
    date: dt.date | None = None
    yaw_convention: str = "ccw-east-rad"
    log_prefix: str = ""
    keep: tuple[str, ...] = ()
    exprs: Mapping[str, str] = field(default_factory=dict)
    preset: str | None = None

    def __post_init__(self) -> None:
        unknown = set(self.columns) - set(FIELDS)
        if unknown:
            raise ValueError(f"--map: unknown field(s) {sorted(unknown)}; fields are {', '.join(FIELDS)}")
        missing = [f for f in ("log_id", "time", "x", "y") if f not in self.columns and f not in self.exprs]
        if missing:
            raise ValueError(f"--map needs {', '.join(missing)} (e.g. --map log_id=id,time=t,x=x,y=y)")
        if ("vx" in self.columns) != ("vy" in self.columns):
            raise ValueError("--map: give both vx and vy (speed is their norm), or neither")
        if self.time_unit not in TIME_UNITS:
            raise ValueError(f"--time-unit must be one of {', '.join(TIME_UNITS)}, got {self.time_unit!r}")
        if self.fps is not None and not (self.fps > 0):
            raise ValueError(f"--fps must be positive, got {self.fps!r}")
        if self.units not in ("m", "ft"):
            raise ValueError(f"--units must be m or ft, got {self.units!r}")
        if self.yaw_convention not in YAW_CONVENTIONS:
            raise ValueError(f"--yaw-convention must be one of {', '.join(YAW_CONVENTIONS)}")
        if self.origin is not None and not (-90 <= self.origin[0] <= 90 and -180 <= self.origin[1] <= 180):
            raise ValueError(f"--origin must be LAT,LON in degrees, got {self.origin}")

    def to_dict(self) -> dict[str, Any]:
        return {"columns": dict(self.columns), "time_unit": self.time_unit, "fps": self.fps, "units": self.units,
                "latlon": self.latlon, "origin": list(self.origin) if self.origin else None,
                "date": self.date.isoformat() if self.date else None, "yaw_convention": self.yaw_convention,
                "log_prefix": self.log_prefix, "keep": list(self.keep), "preset": self.preset,
                "exprs": dict(self.exprs)}


def parse_map(text: str) -> dict[str, str]:
    """``"log_id=id,time=t,x=x,y=y"`` → {field: column}."""
    out: dict[str, str] = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        k, sep, v = part.partition("=")
        if not sep or not k.strip() or not v.strip():
            raise ValueError(f"--map: expected FIELD=COLUMN, got {part!r}")
        out[k.strip()] = v.strip()
    return out


# ---- presets (the published layouts) -------------------------------------------------------------
def _q(c: str) -> str:
    return quote_ident(c)


#: highD ``XX_tracks.csv`` (levelXdata format): frame at 25 Hz, x/y the upper-left corner of the
#: bounding box in image-aligned metres with y pointing down → centre, y flipped up; heading from
#: the velocity; ids restart per recording.
HIGHD = TrackMapping(
    columns={"log_id": "id", "time": "frame"}, fps=25.0, units="m", log_prefix="highD-{stem}/",
    keep=("laneId", "width", "height"), preset="highD",
    exprs={"x": f"{_q('x')} + {_q('width')} / 2", "y": f"-({_q('y')} + {_q('height')} / 2)",
           "yaw": f"atan2(-{_q('yVelocity')}, {_q('xVelocity')})",
           "speed": f"sqrt({_q('xVelocity')} ^ 2 + {_q('yVelocity')} ^ 2)"},
)
#: INTERACTION ``vehicle_tracks_*.csv`` / prediction ``*_train.csv``: timestamp_ms relative to the
#: recording (or case), x/y metres, vx/vy m/s, psi_rad; prediction files add case_id.
INTERACTION = TrackMapping(
    columns={"log_id": "track_id", "time": "timestamp_ms", "x": "x", "y": "y", "yaw": "psi_rad",
             "vx": "vx", "vy": "vy"},
    time_unit="ms", units="m", log_prefix="INTERACTION-{stem}/", keep=("agent_type", "length", "width"),
    preset="INTERACTION",
)
#: NGSIM vehicle trajectories (US-101, I-80, Lankershim, Peachtree): Global_Time epoch ms,
#: Global_X/Y state-plane feet, v_Vel ft/s, v_Acc ft/s²; no heading (derived from the motion).
NGSIM = TrackMapping(
    columns={"log_id": "Location+Vehicle_ID", "time": "Global_Time", "x": "Global_X", "y": "Global_Y",
             "speed": "v_Vel", "accel": "v_Acc"},
    time_unit="ms", units="ft", log_prefix="NGSIM-", keep=("v_Class", "Lane_ID"), preset="NGSIM",
)
PRESETS = {"highD": HIGHD, "INTERACTION": INTERACTION, "NGSIM": NGSIM}


# ---- building the query --------------------------------------------------------------------------
def _reader(path: Path) -> str:
    suffix = "".join(path.suffixes[-2:]).lower()
    if path.suffix.lower() == ".parquet" or suffix.endswith(".parquet"):
        return "read_parquet(?)"
    return "read_csv(?, header = true, auto_detect = true)"


def _columns(con: duckdb.DuckDBPyConnection, path: Path) -> dict[str, str]:
    """Input column name (lower-case) → (real name, DuckDB type)."""
    try:
        rows = con.execute(f"DESCRIBE SELECT * FROM {_reader(path)}", [str(path)]).fetchall()
    except duckdb.Error as exc:
        raise _Unreadable(str(exc).splitlines()[0]) from exc
    return {str(r[0]).lower(): (str(r[0]), str(r[1])) for r in rows}  # type: ignore[misc]


class _Unreadable(Exception):
    pass


_NUMERIC = ("TINYINT", "SMALLINT", "INTEGER", "BIGINT", "HUGEINT", "UTINYINT", "USMALLINT", "UINTEGER",
            "UBIGINT", "FLOAT", "DOUBLE", "DECIMAL")


@dataclass(frozen=True)
class _FileColumns:
    """The columns of one input file, looked up by name in any case."""

    types: dict[str, tuple[str, str]]  # lower-case name → (name as the file spells it, DuckDB type)

    def name(self, c: str) -> str | None:
        hit = self.types.get(c.lower())
        return None if hit is None else hit[0]

    def ref(self, c: str) -> str:
        return f"src.{_q(self.name(c))}"  # type: ignore[arg-type]

    def num(self, c: str) -> str:
        return f"TRY_CAST({self.ref(c)} AS DOUBLE)"


def _file_query(con: duckdb.DuckDBPyConnection, path: Path, m: TrackMapping, summary: ImportSummary,
                origin_holder: list[tuple[float, float]], problems: list[dict[str, Any]]) -> Query | None:
    """The query that reads one input file as drive-log rows; None (counted, and recorded in
    ``problems``) when the file cannot be read or lacks a column the mapping names. With
    ``m.latlon`` the first file also fixes the projection's origin (``origin_holder``)."""
    try:
        cols = _FileColumns(_columns(con, path))
    except _Unreadable as exc:
        summary.skip("unreadable_file", f"{path}: {exc}")
        problems.append({"source_file": str(path), "reason": "unreadable_file", "detail": str(exc)[:500]})
        return None
    mapping = _file_mapping(m, cols)
    missing = _missing_columns(m, mapping, cols)
    if missing:
        detail = f"lacks {missing} (has {sorted(v[0] for v in cols.types.values())})"
        summary.skip("missing_columns", f"{path}: {detail}")
        problems.append({"source_file": str(path), "reason": "missing_columns", "detail": detail})
        return None
    exprs = {f: _rebind(e, cols.name) for f, e in m.exprs.items()}
    prefix = m.log_prefix.replace("{stem}", safe_name(path.name.split(".")[0]))
    sel = [f"{_log_id_expr(mapping, exprs, cols)} AS log_id",
           f"{_time_us_expr(path, m, mapping, exprs, cols)} AS timestamp_us"]
    sel += _value_columns(m, mapping, exprs, cols)
    sel += _kept_columns(path, m, cols, summary)
    if m.latlon and not origin_holder:
        origin_holder.append(m.origin or _first_latlon(con, path, mapping, exprs, cols.ref))
    sql = f"SELECT {', '.join(sel)} FROM {_reader(path)} AS src"
    # the log prefix is bound (it comes from a file name); it is the first placeholder in the text
    return Query(sql, [prefix, str(path)], label=str(path), size_bytes=path.stat().st_size)


def _file_mapping(m: TrackMapping, cols: _FileColumns) -> dict[str, str]:
    """The mapping's columns, adjusted to what an INTERACTION file has."""
    mapping = dict(m.columns)
    if m.preset == "INTERACTION":
        if cols.name("case_id") is not None:
            mapping["log_id"] = "case_id+track_id"
        if cols.name("psi_rad") is None:
            mapping.pop("yaw", None)  # pedestrian files have no heading
    return mapping


def _missing_columns(m: TrackMapping, mapping: Mapping[str, str], cols: _FileColumns) -> list[str]:
    """The input columns that the mapping and the preset's expressions name and the file lacks."""
    needed: list[str] = []
    for f, c in mapping.items():
        needed += c.split("+") if f == "log_id" else [c]
    for e in m.exprs.values():
        needed += [c for c in _expr_columns(e)]
    return sorted({c for c in needed if cols.name(c) is None})


def _log_id_expr(mapping: Mapping[str, str], exprs: Mapping[str, str], cols: _FileColumns) -> str:
    """The log id: the bound prefix, then the log_id column (several joined by ``/``)."""
    parts = [f"CAST({cols.ref(c)} AS VARCHAR)" for c in mapping["log_id"].split("+")] if "log_id" in mapping else \
        [f"CAST({exprs['log_id']} AS VARCHAR)"]
    log_id = "concat_ws('/', " + ", ".join(parts) + ")" if len(parts) > 1 else parts[0]
    return f"(? || {log_id})"


def _time_us_expr(path: Path, m: TrackMapping, mapping: Mapping[str, str], exprs: Mapping[str, str],
                  cols: _FileColumns) -> str:
    """The time in µs since the epoch: a timestamp column as it is; numbers scaled by the time
    unit (or frame rate) and offset by ``m.date`` for relative clocks; NULL when not finite."""
    if "time" in exprs:
        t_raw, t_type = f"TRY_CAST({exprs['time']} AS DOUBLE)", "DOUBLE"
    else:
        t_type = cols.types[mapping["time"].lower()][1].upper()
        t_raw = cols.ref(mapping["time"])
    if t_type.startswith("TIMESTAMP") or t_type == "DATE":
        if m.date is not None:
            raise ValueError(f"{path}: the time column {mapping['time']!r} holds timestamps; --date is for "
                             "relative clocks")
        return f"epoch_us(CAST({t_raw} AS TIMESTAMPTZ))"
    sec = (1.0 / m.fps) if m.fps else TIME_UNITS[m.time_unit]
    t_num = t_raw if t_type.startswith(_NUMERIC) and "time" not in exprs else f"TRY_CAST({t_raw} AS DOUBLE)"
    base = 0 if m.date is None else int(dt.datetime(m.date.year, m.date.month, m.date.day,
                                                    tzinfo=dt.UTC).timestamp() * 1_000_000)
    return (f"CASE WHEN isfinite(CAST({t_num} AS DOUBLE)) AND abs(CAST({t_num} AS DOUBLE)) < 1e19 "
            f"THEN {base} + CAST(round(CAST({t_num} AS DOUBLE) * {sec!r} * 1e6) AS BIGINT) END")


def _value_columns(m: TrackMapping, mapping: Mapping[str, str], exprs: Mapping[str, str],
                   cols: _FileColumns) -> list[str]:
    """The select items of x, y, yaw and, where mapped, speed, accel, yaw_rate and vehicle_id, in
    metres, radians (wrapped to (−π, π]) and seconds."""

    def field_expr(f: str) -> str | None:
        if f in exprs:
            return f"TRY_CAST({exprs[f]} AS DOUBLE)"
        if f in mapping:
            return cols.num(mapping[f])
        return None

    scale = FT if m.units == "ft" else 1.0
    x, y = field_expr("x"), field_expr("y")
    if not m.latlon:
        x, y = f"({x}) * {scale!r}", f"({y}) * {scale!r}"
    yaw = field_expr("yaw")
    if yaw is not None:
        yaw = {"ccw-east-rad": yaw, "ccw-east-deg": f"radians({yaw})",
               "cw-north-deg": f"radians(90 - ({yaw}))", "cw-north-rad": f"(pi() / 2 - ({yaw}))"}[m.yaw_convention]
        # wrap to (−π, π] as the importers' wrap_angle does
        yaw = f"(pi() - ((pi() - ({yaw})) - 2 * pi() * floor((pi() - ({yaw})) / (2 * pi()))))"
    speed = field_expr("speed")
    if speed is None and "vx" in mapping:
        speed = f"sqrt({cols.num(mapping['vx'])} ^ 2 + {cols.num(mapping['vy'])} ^ 2)"
    if speed is not None:
        speed = f"({speed}) * {scale!r}"
    accel = field_expr("accel")
    if accel is not None:
        accel = f"({accel}) * {scale!r}"
    sel = [f"{x} AS x", f"{y} AS y", f"{yaw if yaw is not None else 'NULL::DOUBLE'} AS yaw"]
    for f, e in (("speed", speed), ("accel", accel), ("yaw_rate", field_expr("yaw_rate"))):
        if e is not None:
            sel.append(f"{e} AS {f}")
    if "vehicle_id" in mapping:
        sel.append(f"CAST({cols.ref(mapping['vehicle_id'])} AS VARCHAR) AS vehicle_id")
    return sel


def _kept_columns(path: Path, m: TrackMapping, cols: _FileColumns, summary: ImportSummary) -> list[str]:
    """The select items of the further columns kept (``m.keep``); those the file lacks are noted."""
    sel: list[str] = []
    for k in m.keep:
        if cols.name(k) is not None and k.lower() not in {"log_id", "timestamp_us", "x", "y", "yaw"}:
            sel.append(f"{cols.ref(k)} AS {_q(cols.name(k))}")  # type: ignore[arg-type]
        elif cols.name(k) is None:
            summary.notes.setdefault("kept_columns_absent", []).append(f"{path.name}: {k}")
    return sel


def _expr_columns(expr: str) -> list[str]:
    """The quoted identifiers of a preset expression."""
    out, i = [], 0
    while True:
        a = expr.find('"', i)
        if a < 0:
            return out
        b = expr.find('"', a + 1)
        out.append(expr[a + 1:b])
        i = b + 1


def _rebind(expr: str, col: Any) -> str:
    """A preset expression with its identifiers spelled as the file spells them, qualified."""
    for c in set(_expr_columns(expr)):
        expr = expr.replace(_q(c), f"src.{_q(col(c))}")
    return expr


def _first_latlon(con: duckdb.DuckDBPyConnection, path: Path, mapping: Mapping[str, str],
                  exprs: Mapping[str, str], ref: Any) -> tuple[float, float]:
    x = exprs.get("x") or f"TRY_CAST({ref(mapping['x'])} AS DOUBLE)"
    y = exprs.get("y") or f"TRY_CAST({ref(mapping['y'])} AS DOUBLE)"
    row = con.execute(f"SELECT {y}, {x} FROM {_reader(path)} AS src WHERE isfinite({x}) AND isfinite({y}) "
                      f"AND abs({y}) <= 90 AND abs({x}) <= 180 LIMIT 1", [str(path)]).fetchone()
    if row is None:
        raise ImporterError(f"{path}: no row with a valid latitude / longitude to centre the frame on", path=path)
    return float(row[0]), float(row[1])


def _projector(origin: tuple[float, float]) -> Any:
    from pyproj import CRS, Transformer

    lat0, lon0 = origin
    local = CRS.from_proj4(f"+proj=tmerc +lat_0={lat0!r} +lon_0={lon0!r} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m")
    return Transformer.from_crs("EPSG:4326", local, always_xy=True)


def _latlon_batch(transformer: Any) -> Any:
    def fn(t: pa.Table) -> pa.Table:
        lon = np.asarray(t.column("x").to_numpy(zero_copy_only=False), np.float64)
        lat = np.asarray(t.column("y").to_numpy(zero_copy_only=False), np.float64)
        bad = ~(np.isfinite(lon) & np.isfinite(lat) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180))
        e, n = transformer.transform(np.where(bad, 0.0, lon), np.where(bad, 0.0, lat))
        e, n = np.asarray(e, np.float64), np.asarray(n, np.float64)
        e[bad] = np.nan
        n[bad] = np.nan
        t = t.set_column(t.column_names.index("x"), "x", pa.array(e))
        return t.set_column(t.column_names.index("y"), "y", pa.array(n))
    return fn


def import_tracks(
    files: Sequence[str | os.PathLike[str]],
    lake: str | os.PathLike[str] | Lake,
    mapping: TrackMapping | None = None,
    *,
    preset: str | None = None,
    name: str | None = None,
    progress: ProgressFn | None = None,
    **overrides: Any,
) -> ImportSummary:
    """Import tracks files (CSV or Parquet) into ``lake``.

    mapping: the columns and conversions (:class:`TrackMapping`); or ``preset`` (a key of
    :data:`PRESETS`), with ``overrides`` (TrackMapping fields, e.g. ``date=``) applied to it. name:
    the import's name (files, record, quarantine stage; default the first file's stem, after the
    preset's name): importing under the same name again replaces the earlier import.
    """
    if mapping is None:
        if preset is None:
            raise ImporterError("import_tracks needs mapping= or preset=")
        if preset not in PRESETS:
            raise ImporterError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
        mapping = PRESETS[preset]
    if overrides:
        mapping = replace(mapping, **overrides)
    paths = [Path(f).expanduser().resolve() for f in files]
    if not paths:
        raise ImporterError("no tracks files given")
    for p in paths:
        if not p.is_file():
            raise ImporterError(f"no tracks file {p}", path=p)
    relative = mapping.fps is not None or mapping.date is not None
    if mapping.preset in ("highD", "INTERACTION") and mapping.date is None:
        raise ImporterError(f"{mapping.preset} clocks are relative to the recording: give --date YYYY-MM-DD "
                            "to place them on a day")
    if mapping.fps is not None and mapping.date is None:
        raise ImporterError("a frame-counter clock (--fps) is relative: give --date YYYY-MM-DD")
    stem = safe_name(paths[0].name.split(".")[0])
    name = name or (f"{mapping.preset}-{stem}" if mapping.preset else stem)
    summary_probe = ImportSummary(source="tracks", lake="")
    con = duckdb.connect(":memory:")
    origin: list[tuple[float, float]] = []
    problems: list[dict[str, Any]] = []
    try:
        queries = [q for q in (_file_query(con, p, mapping, summary_probe, origin, problems) for p in paths)
                   if q is not None]
    except ValueError as exc:
        raise ImporterError(str(exc)) from exc
    finally:
        con.close()
    if not queries:
        reasons = "; ".join(f"{k}: {v[0]}" for k, v in summary_probe.skipped_examples.items())
        raise ImporterError(f"none of the {len(paths)} tracks file(s) can be imported ({reasons})", path=paths[0])
    derive = ("yaw" not in mapping.columns and "yaw" not in mapping.exprs) or mapping.preset == "INTERACTION"
    batch_fn = _latlon_batch(_projector(origin[0])) if mapping.latlon else None
    notes: dict[str, Any] = {"mapping": mapping.to_dict(), "clock": "relative, placed on " + mapping.date.isoformat()
                             if relative and mapping.date else "epoch"}
    if mapping.latlon:
        notes["projection"] = {"crs": "transverse Mercator (WGS84), x east / y north, metres",
                               "origin_lat_lon": list(origin[0])}
    if mapping.units == "ft":
        notes["units"] = "feet converted to metres (x, y, speed, accel × 0.3048)"
    opts = StreamOptions(name=name, prefix=FILE_PREFIX, derive_yaw=derive,
                         bucket_bytes=(16 << 20) if all(q.label.endswith(".parquet") for q in queries) else 48 << 20)
    return write_tracks(lake, queries, opts, source="tracks", batch_fn=batch_fn, summary=summary_probe,
                        file_problems=problems,
                        params={"files": [str(p) for p in paths], "mapping": mapping.to_dict()},
                        notes=notes, record_extra={"projection": notes.get("projection")}, progress=progress)
