"""Does a refactor leave the nightly job's output unchanged? Run `curation nightly` with two git
revisions of this repository on the same input lake and compare everything the job writes.

    python benchmarks/compare_revisions.py --before REV --after REV                 # the demo lake
    python benchmarks/compare_revisions.py --before REV --after REV --synth-states 1000000
    python benchmarks/compare_revisions.py --before REV --after REV --out docs/benchmarks/refactor_equivalence.md

Each revision is checked out with ``git worktree add --detach`` (removed afterwards) and its own code
runs the job: ``PYTHONPATH=<worktree> python -m curation.cli nightly --lake <its lake> --config
<its jobs/nightly.toml>`` (``--before-config`` / ``--after-config`` replace that file). The input
drive logs are generated once and hard-linked into each revision's lake (the job only reads them).

Compared: the set of Delta tables under ``tables/``, each table's schema, row count and contents
(sorted by the table's key columns), and every file of the annotation manifest folders. Floats are
compared bit for bit (the max absolute difference is reported where they differ). Values that differ
between any two runs are left out: the timestamp and timing columns and JSON keys listed in
``IGNORED_COLUMNS`` / ``IGNORED_KEYS``. Run ids are not left out but renamed ``{run N}`` (N: the
run's rank among the lake's run ids, which sort by creation time), and each lake's own folder is
renamed ``{lake}``, in every string value, so a column that points at the wrong run or a path
outside the lake still shows as a difference.

Exit status 0: identical; 1: any difference; 2: a revision's job failed or the setup did.
``--work DIR`` keeps the input lake and each revision's lake there; a later call with the same
``--work`` reuses a revision's finished run when the commit, the config file's content and the
input are the same (printed as "reused").
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from deltalake import DeltaTable

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import emit, machine  # noqa: E402

REPO = Path(__file__).resolve().parent.parent

#: per table, the columns left out of the comparison because they differ between any two runs
#: (wall-clock times and timings; from curation/tables.py)
IGNORED_COLUMNS: dict[str, tuple[str, ...]] = {
    "clusters": ("first_seen_at", "last_seen_at"),
    "runs": ("started_at", "finished_at", "timings"),
    "selections": ("selected_at",),
    "labels": ("labeled_at",),
    "metrics": ("created_at",),
}
#: columns holding run ids: compared after renaming each run id to ``{run N}``
RUN_ID_COLUMNS: dict[str, tuple[str, ...]] = {
    "trajectory_states": ("states_run_id",),
    "assignments": ("states_run_id", "run_id"),
    "micro_clusters": ("created_run", "updated_run"),   # the one-table layout of earlier revisions
    "micro_cluster_versions": ("created_run", "updated_run"),
    "micro_novelty": ("run_id",),
    "clusters": ("first_seen_run", "last_seen_run"),
    "quarantine": ("run_id",),
    "runs": ("run_id",),
    "labels": ("manifest_run_id", "run_id"),
    "selections": ("run_id",),
    "metrics": ("run_id", "manifest_run_id"),
}
#: JSON keys (in runs.params/counts and the manifest's JSON files) left out at any depth:
#: wall-clock times, timings, host and process ids; besides these, every key ending in ``_s``
IGNORED_KEYS = ("timings", "seconds", "created_at", "started_at", "finished_at", "host", "pid")
#: the columns a table is sorted by before comparing rows (all columns where a table is not listed
#: or its key is not unique)
SORT_KEYS: dict[str, tuple[str, ...]] = {
    "trajectory_states": ("state_id",),
    "assignments": ("state_id",),
    "micro_clusters": ("micro_id",),
    "micro_cluster_versions": ("revision", "micro_id"),
    "micro_novelty": ("micro_id",),
    "clusters": ("cluster_id",),
    "runs": ("run_id", "command"),
    "selections": ("run_id", "rank"),
    "labels": ("state_id", "run_id"),
    "metrics": ("run_id", "model", "metric"),
    "manifest.parquet": ("rank",),
    "segments.parquet": ("log_id", "start_us"),
}
#: drive logs per generated state (bench_nightly.py: 7.1M raw rows gave 0.96M states)
ROWS_PER_STATE = 7.4
MAX_EXAMPLES = 3


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", required=True, help="git revision of the reference code")
    p.add_argument("--after", required=True, help="git revision of the changed code")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lake", choices=["demo"], default="demo",
                   help="input: the lake `curation demo` generates (8 vehicles, 2 days, seed 0)")
    g.add_argument("--synth-states", type=int, default=None, metavar="N",
                   help="input: a generated lake of about N trajectory-states (50 vehicles, 2 days)")
    p.add_argument("--synth-seed", type=int, default=21, help="with --synth-states: the simulator's seed")
    p.add_argument("--per-date", action="store_true",
                   help="one night per drive-log date, oldest first (`nightly --date D`), so the later nights "
                        "run the incremental paths; default: one night over every date")
    p.add_argument("--before-config", type=Path, default=None,
                   help="TOML for the before run (default: jobs/nightly.toml of the before revision)")
    p.add_argument("--after-config", type=Path, default=None,
                   help="TOML for the after run (default: jobs/nightly.toml of the after revision)")
    p.add_argument("--python", default=sys.executable, help="interpreter that runs both revisions")
    p.add_argument("--work", type=Path, default=None,
                   help="keep the input and the revisions' lakes here, and reuse finished runs (default: a "
                        "temporary folder, removed)")
    p.add_argument("--out", type=Path, default=None, help="also write the markdown block to this file")
    args = p.parse_args(argv)

    work = args.work or Path(tempfile.mkdtemp(prefix="compare-revs-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        return _compare(args, work.resolve(), sys.argv if argv is None else ["compare_revisions.py", *argv])
    except SetupError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)


class SetupError(RuntimeError):
    """A revision could not be checked out, or its job failed."""


def _compare(args: argparse.Namespace, work: Path, argv: list[str]) -> int:
    revs = {"before": _resolve(args.before), "after": _resolve(args.after)}
    input_lake, input_desc = build_input(work, args.synth_states, args.synth_seed)
    lakes: dict[str, Path] = {}
    runs: dict[str, dict[str, Any]] = {}
    for side in ("before", "after"):
        config = getattr(args, f"{side}_config")
        lakes[side], runs[side] = run_revision(side, revs[side], config, input_lake, work, args.python,
                                               args.per_date)
    differences, rows = compare_lakes(lakes["before"], lakes["after"])
    states = rows.get("trajectory_states", ("?", "?"))[0]
    lines = report(argv, revs, runs, input_desc, states, rows, differences)
    emit(lines, args.out)
    return 1 if differences else 0


# ---- running the revisions -----------------------------------------------------------------------
def _git(*args: str) -> str:
    out = subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True)
    if out.returncode:
        raise SetupError(f"git {' '.join(args)}: {out.stderr.strip()}")
    return out.stdout.strip()


def _resolve(rev: str) -> str:
    return _git("rev-parse", "--verify", f"{rev}^{{commit}}")


def build_input(work: Path, synth_states: int | None, seed: int) -> tuple[Path, str]:
    """The input drive logs, generated once per ``work`` folder (a marker file records the settings)."""
    from curation.synth import SynthConfig, synthesize

    if synth_states is None:  # the settings of `curation demo` (curation/cli.py: cmd_demo)
        cfg = SynthConfig(vehicles=8, days=2, seed=0)
        desc = "the demo lake (`curation demo`'s generator: 8 vehicles, 2 days, seed 0)"
    else:
        rows = round(synth_states * ROWS_PER_STATE)
        cfg = SynthConfig(vehicles=50, days=2, seed=seed, rows_target=rows)
        desc = f"a generated lake for ~{synth_states:,} states (50 vehicles, 2 days, seed {seed}, {rows:,} rows)"
    lake = work / "input"
    marker = work / "input.json"
    if marker.exists() and json.loads(marker.read_text()).get("desc") == desc:
        print(f"input: reusing {lake} ({desc})", file=sys.stderr)
        return lake, desc
    shutil.rmtree(lake, ignore_errors=True)
    marker.unlink(missing_ok=True)
    t0 = time.perf_counter()
    s = synthesize(str(lake), cfg)
    marker.write_text(json.dumps({"desc": desc, "rows": s.rows}))
    print(f"input: {s.rows:,} rows in {s.logs} logs ({time.perf_counter() - t0:.1f} s) -> {lake}", file=sys.stderr)
    return lake, desc


def _fingerprint(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(folder.rglob("*")):
        if f.is_file():
            st = f.stat()
            h.update(f"{f.relative_to(folder)}:{st.st_size}:{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def _dates(lake: Path) -> list[str]:
    return sorted(d.name.removeprefix("date=") for d in (lake / "drive_logs").glob("date=*") if d.is_dir())


def run_revision(side: str, commit: str, config: Path | None, input_lake: Path, work: Path,
                 python: str, per_date: bool) -> tuple[Path, dict[str, Any]]:
    """Check ``commit`` out in a temporary worktree and run its nightly job (once, or once per date)
    on a fresh lake that hard-links the input's drive logs; return the lake and what the runs printed."""
    tree = Path(tempfile.mkdtemp(prefix=f"rev-{side}-", dir=work))
    tree.rmdir()
    _git("worktree", "add", "--detach", str(tree), commit)
    try:
        cfg = config.resolve() if config is not None else tree / "jobs" / "nightly.toml"
        cfg_text = cfg.read_bytes() if cfg.exists() else b""
        nights: list[list[str]] = [["--date", d] for d in _dates(input_lake)] if per_date else [[]]
        key = hashlib.sha256(commit.encode() + cfg_text + _fingerprint(input_lake).encode()
                             + (json.dumps(nights).encode() if per_date else b"")).hexdigest()[:12]
        lake = work / f"{side}-{commit[:12]}-{key}"
        done = lake / "compare_run.json"
        if done.exists():
            info = json.loads(done.read_text())
            info["reused"] = True
            print(f"{side}: reusing the finished run in {lake}", file=sys.stderr)
            return lake, info
        shutil.rmtree(lake, ignore_errors=True)
        lake.mkdir()
        subprocess.run(["cp", "-al", str(input_lake / "drive_logs"), str(lake / "drive_logs")], check=True)
        env = {**os.environ, "PYTHONPATH": str(tree)}
        where = subprocess.run([python, "-c", "import curation; print(curation.__file__)"], env=env, cwd=tree,
                               capture_output=True, text=True)
        if not where.stdout.strip().startswith(str(tree)):
            raise SetupError(f"{side}: `import curation` did not load {tree}: {where.stdout.strip()} {where.stderr}")
        base = [python, "-m", "curation.cli", "nightly", "--lake", str(lake), "--json", "-q"]
        if cfg.exists():
            base += ["--config", str(cfg)]
        t0 = time.perf_counter()
        summaries = []
        for night in nights:
            print(f"{side}: {commit[:12]}: {' '.join(base + night)}", file=sys.stderr)
            proc = subprocess.run(base + night, env=env, cwd=tree, capture_output=True, text=True)
            if proc.returncode:
                raise SetupError(f"{side} ({commit[:12]}): the job exited {proc.returncode}:\n{proc.stderr[-3000:]}")
            summaries.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        wall = time.perf_counter() - t0
        info = {"commit": commit, "config": str(config) if config else "jobs/nightly.toml of the revision",
                "config_sha256": hashlib.sha256(cfg_text).hexdigest()[:12], "wall_s": round(wall, 1),
                "nights": len(nights), "summaries": summaries, "reused": False}
        done.write_text(json.dumps(info))
        print(f"{side}: done in {wall:.1f} s", file=sys.stderr)
        return lake, info
    finally:
        _git("worktree", "remove", "--force", str(tree))


# ---- normalising ---------------------------------------------------------------------------------
class Names:
    """Renames one lake's run ids to ``{run N}`` and its folder to ``{lake}`` in strings."""

    def __init__(self, lake: Path, run_ids: list[str]) -> None:
        self.lake = str(lake)
        self.runs = {r: f"{{run {i}}}" for i, r in enumerate(sorted(set(run_ids)))}

    def text(self, s: str) -> str:
        s = s.replace(self.lake, "{lake}")
        for r, name in self.runs.items():
            s = s.replace(r, name)
        return s

    def column(self, arr: pa.ChunkedArray | pa.Array) -> pa.ChunkedArray | pa.Array:
        arr = pc.replace_substring(arr, self.lake, "{lake}")
        for r, name in self.runs.items():
            arr = pc.replace_substring(arr, r, name)
        return arr

    def value(self, v: Any) -> Any:
        """A JSON-like value with strings renamed and ignored keys dropped, at any depth."""
        if isinstance(v, str):
            return self.text(v)
        if isinstance(v, dict):
            return {self.text(k): self.value(x) for k, x in v.items() if not _ignored_key(k)}
        if isinstance(v, list):
            return [self.value(x) for x in v]
        return v


def _ignored_key(k: str) -> bool:
    return k in IGNORED_KEYS or k.endswith("_s")


def _strings(t: pa.Table, names: Names) -> pa.Table:
    for i, f in enumerate(t.schema):
        if pa.types.is_string(f.type) or pa.types.is_large_string(f.type):
            t = t.set_column(i, f, names.column(t.column(i)))
    return t


def _runs_rows(t: pa.Table, names: Names) -> pa.Table:
    """``runs`` with its JSON columns parsed, renamed and stripped of timing keys, re-serialised sorted."""
    cols = {}
    for c in t.column_names:
        vals = t.column(c).to_pylist()
        if c in ("params", "counts"):
            vals = [None if v is None else json.dumps(names.value(json.loads(v)), sort_keys=True) for v in vals]
        cols[c] = vals
    return pa.table(cols, schema=t.schema)


def read_table(lake: Path, name: str, names: Names) -> pa.Table:
    t = DeltaTable(str(lake / "tables" / name)).to_pyarrow_dataset().to_table()
    return prepare(t, name, names)


def prepare(t: pa.Table, name: str, names: Names) -> pa.Table:
    """Drop the ignored columns, rename run ids and the lake folder, sort by the key columns."""
    t = t.drop_columns([c for c in IGNORED_COLUMNS.get(name, ()) if c in t.column_names])
    if name == "runs":
        t = _runs_rows(t, names)
    t = _strings(t, names)
    t = t.select(sorted(t.column_names))  # Delta may order partition columns differently
    return sort_rows(t, name)


def sort_rows(t: pa.Table, name: str) -> pa.Table:
    key = [c for c in SORT_KEYS.get(name, ()) if c in t.column_names]
    if key and t.group_by(key).aggregate([]).num_rows == t.num_rows:
        return t.sort_by([(c, "ascending") for c in key])
    scalar = [f.name for f in t.schema if not pa.types.is_nested(f.type)]
    return t.sort_by([(c, "ascending") for c in scalar]) if scalar else t


# ---- comparing -----------------------------------------------------------------------------------
def _flat_floats(arr: pa.Array) -> tuple[pa.Array, list[pa.Array]] | None:
    """The float values under (possibly nested) lists and the lists' lengths, or None if not floats."""
    lengths = []
    while pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
        lengths.append(pc.list_value_length(arr))
        arr = arr.flatten()
    return (arr, lengths) if pa.types.is_floating(arr.type) else None


def column_difference(a: pa.Array, b: pa.Array) -> tuple[np.ndarray, float | None]:
    """Rows where two equal-length columns differ (floats: by their bits; NaN = NaN), and the max
    absolute difference of the float values where the column holds floats of the same shape."""
    if a.equals(b):
        return np.zeros(0, dtype=np.int64), None
    fa, fb = _flat_floats(a), _flat_floats(b)
    if fa and fb and len(fa[1]) == len(fb[1]) and (not fa[1] or a.is_null().equals(b.is_null())) \
            and all(x.fill_null(0).equals(y.fill_null(0)) for x, y in zip(fa[1], fb[1], strict=True)):
        va = fa[0].fill_null(0).to_numpy(zero_copy_only=False).astype(np.float64)
        vb = fb[0].fill_null(0).to_numpy(zero_copy_only=False).astype(np.float64)
        null_a = fa[0].is_null().to_numpy(zero_copy_only=False)
        null_b = fb[0].is_null().to_numpy(zero_copy_only=False)
        valid = ~null_a & ~null_b
        bits = (va.view(np.int64) != vb.view(np.int64)) & ~(np.isnan(va) & np.isnan(vb))
        bad = (null_a != null_b) | (valid & bits)
        if not bad.any():
            return np.zeros(0, dtype=np.int64), None
        delta = np.abs(va - vb)[valid & bits]
        maxdiff = float(np.nanmax(delta)) if (~np.isnan(delta)).any() else None
        owner = np.arange(len(a))  # the row of each flattened value
        for lengths in fa[1]:
            owner = np.repeat(owner, lengths.fill_null(0).to_numpy(zero_copy_only=False))
        return np.unique(owner[bad]), maxdiff
    if pa.types.is_nested(a.type):
        return np.array([i for i in range(len(a)) if a[i] != b[i]], dtype=np.int64), None
    ne = pc.fill_null(pc.not_equal(a, b), True)
    same = pc.or_(pc.and_(a.is_null(), b.is_null()), pc.fill_null(pc.equal(a, b), False))
    return np.flatnonzero(pc.and_not(ne, same).to_numpy(zero_copy_only=False)), None


def compare_tables(a: pa.Table, b: pa.Table, name: str, kind: str | None = None) -> list[str]:
    """Differences between two prepared tables (``kind``: the name in ``SORT_KEYS``, default ``name``):
    schema, row count, then column by column."""
    out = []
    if a.schema != b.schema:
        sa = {f.name: str(f.type) for f in a.schema}
        sb = {f.name: str(f.type) for f in b.schema}
        changed = sorted(c for c in sa.keys() | sb.keys() if sa.get(c) != sb.get(c))
        return [f"{name}: schema differs in " + ", ".join(f"{c} ({sa.get(c, 'absent')} -> {sb.get(c, 'absent')})"
                                                         for c in changed)]
    if a.num_rows != b.num_rows:
        return [f"{name}: {a.num_rows:,} rows before, {b.num_rows:,} after"]
    key = [c for c in SORT_KEYS.get(kind or name, ()) if c in a.column_names]
    for c in a.column_names:
        ca, cb = a.column(c).combine_chunks(), b.column(c).combine_chunks()
        rows, maxdiff = column_difference(ca, cb)
        if not len(rows):
            continue
        extra = f", max abs difference {maxdiff:.3g}" if maxdiff is not None else ""
        examples = []
        for i in rows[:MAX_EXAMPLES]:
            where = ", ".join(f"{k}={a.column(k)[int(i)].as_py()!r}" for k in key) or f"row {int(i)} (sorted)"
            examples.append(f"{where}: {_pair(ca[int(i)].as_py(), cb[int(i)].as_py())}")
        out.append(f"{name}.{c}: {len(rows):,} of {a.num_rows:,} rows differ{extra}; first: " + "; ".join(examples))
    return out


def _pair(a: Any, b: Any, n: int = 120) -> str:
    """``a -> b``, long values shown from a little before their first difference."""
    sa, sb = repr(a), repr(b)
    if len(sa) <= n and len(sb) <= n:
        return f"{sa} -> {sb}"
    i = next((k for k, (x, y) in enumerate(zip(sa, sb, strict=False)) if x != y), min(len(sa), len(sb)))
    start = max(0, i - 30)
    return f"…{sa[start:start + n]}… -> …{sb[start:start + n]}… (from character {start})"


def _run_names(lake: Path) -> Names:
    runs = DeltaTable(str(lake / "tables" / "runs")).to_pyarrow_dataset().to_table(columns=["run_id"])
    return Names(lake, runs.column("run_id").to_pylist())


def compare_lakes(before: Path, after: Path) -> tuple[list[str], dict[str, tuple[int, int]]]:
    """All differences between the two lakes' tables and manifests, and the row counts compared."""
    names = {"before": _run_names(before), "after": _run_names(after)}
    diffs: list[str] = []
    rows: dict[str, tuple[int, int]] = {}
    tb = {p.name for p in (before / "tables").iterdir() if (p / "_delta_log").is_dir()}
    ta = {p.name for p in (after / "tables").iterdir() if (p / "_delta_log").is_dir()}
    if tb != ta:
        diffs.append(f"tables: only before: {sorted(tb - ta) or '-'}; only after: {sorted(ta - tb) or '-'}")
    for name in sorted(tb & ta):
        a, b = read_table(before, name, names["before"]), read_table(after, name, names["after"])
        rows[name] = (a.num_rows, b.num_rows)
        diffs += compare_tables(a, b, name)
    manifest_diffs, manifest_rows = compare_manifests(before, after, names["before"], names["after"])
    return diffs + manifest_diffs, {**rows, **manifest_rows}


def _manifest_files(lake: Path, names: Names) -> dict[str, Path]:
    folder = lake / "manifests"
    if not folder.is_dir():
        return {}
    return {f"manifests/{names.text(d.name)}/{f.name}": f
            for d in sorted(folder.iterdir()) if d.is_dir() and not d.name.startswith(".")
            for f in sorted(d.iterdir()) if f.is_file()}


def compare_manifests(before: Path, after: Path, nb: Names, na: Names) -> tuple[list[str], dict[str, tuple[int, int]]]:
    """Every file of every manifest folder: Parquet as tables, JSON and JSON lines parsed, other files
    line by line."""
    fb, fa = _manifest_files(before, nb), _manifest_files(after, na)
    diffs = []
    rows: dict[str, tuple[int, int]] = {}
    if fb.keys() != fa.keys():
        diffs.append(f"manifest files: only before: {sorted(fb.keys() - fa.keys()) or '-'}; "
                     f"only after: {sorted(fa.keys() - fb.keys()) or '-'}")
    for rel in sorted(fb.keys() & fa.keys()):
        pb, pa_ = fb[rel], fa[rel]
        if rel.endswith(".parquet"):
            base = Path(rel).name
            tb = sort_rows(_strings(pq.read_table(pb), nb), base)
            ta = sort_rows(_strings(pq.read_table(pa_), na), base)
            rows[rel] = (tb.num_rows, ta.num_rows)
            diffs += compare_tables(tb, ta, rel, base)
            continue
        if rel.endswith(".jsonl"):
            vb = [nb.value(json.loads(ln)) for ln in pb.read_text().splitlines()]
            va = [na.value(json.loads(ln)) for ln in pa_.read_text().splitlines()]
            rows[rel] = (len(vb), len(va))
        elif rel.endswith(".json"):
            vb, va = [nb.value(json.loads(pb.read_text()))], [na.value(json.loads(pa_.read_text()))]
            rows[rel] = (1, 1)
        else:  # any other file: its lines, renamed
            vb, va = nb.text(pb.read_text()).splitlines(), na.text(pa_.read_text()).splitlines()
            rows[rel] = (len(vb), len(va))
        if vb != va:
            first = next((i for i, (x, y) in enumerate(zip(vb, va, strict=False)) if x != y), min(len(vb), len(va)))
            diffs.append(f"{rel}: {len(vb)} / {len(va)} records, first difference at record {first}: "
                         + _pair(vb[first] if first < len(vb) else None, va[first] if first < len(va) else None, 300))
    return diffs, rows


# ---- the report ----------------------------------------------------------------------------------
def report(argv: list[str], revs: dict[str, str], runs: dict[str, dict[str, Any]], input_desc: str,
           states: Any, rows: dict[str, tuple[int, int]], differences: list[str]) -> list[str]:
    bad = {name for name in rows for d in differences if d.startswith((f"{name}:", f"{name}."))}
    lines = [
        f"### Refactor equivalence: {revs['before'][:12]} -> {revs['after'][:12]}: "
        + ("IDENTICAL" if not differences else f"{len(differences)} DIFFERENCE(S)"),
        "",
        f"- command: `python benchmarks/{' '.join([Path(argv[0]).name, *argv[1:]])}`",
        f"- machine: {machine()}",
        f"- date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC",
        f"- input: {input_desc}; {states:,} trajectory-states" if isinstance(states, int)
        else f"- input: {input_desc}",
    ]
    for side in ("before", "after"):
        r = runs[side]
        subject = _git("log", "-1", "--format=%s", r["commit"])[:90]
        lines.append(f"- {side}: `{r['commit'][:12]}` ({subject}); config: {r['config']} "
                     f"(sha256 {r['config_sha256']}); {r.get('nights', 1)} night(s), job wall {r['wall_s']} s"
                     + (" (reused from an earlier call)" if r["reused"] else ""))
    lines += [
        "- ignored columns: " + "; ".join(f"{t}: {', '.join(c)}" for t, c in IGNORED_COLUMNS.items()),
        "- ignored JSON keys (runs.params/counts, manifest JSON files), at any depth: "
        + ", ".join(IGNORED_KEYS) + ", and every key ending in `_s`",
        "- run ids renamed `{run N}` and the lake folder `{lake}` in every string value before comparing (the run-id columns: "
        + "; ".join(f"{t}: {', '.join(c)}" for t, c in RUN_ID_COLUMNS.items()) + ")",
        "- floats compared bit for bit",
        "",
        "| table / file | rows before | rows after | identical |",
        "|---|---:|---:|---|",
    ]
    for name, (nb, na) in rows.items():
        lines.append(f"| {name} | {nb:,} | {na:,} | {'no' if name in bad else 'yes'} |")
    if differences:
        lines += ["", "Differences:", ""] + [f"- {d}" for d in differences]
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
