"""Benchmark: many nights of a growing lake — does a night cost what the night brings?

    python benchmarks/bench_streaming.py --src .bench/fleet --nights 25 --out docs/benchmarks/streaming_nights.md

``--src`` holds one generated fleet-day per date (``curation synth --vehicles 50 --days 1 --start
DATE --seed S``, about 450k trajectory-states each; missing dates are generated, seed 500 + day).
Night i copies date i into a fresh lake, runs ``curation nightly`` as its own process (wall time
and that process's peak RSS from ``wait4``), then records the night's selection as annotated with
``curation labels add`` (also its own process, timed), as a team would every morning. Per night it
reports the states in the lake, the nightly wall time and peak RSS, the clustering run's mode,
summary size and resolution, and the stage timings from ``runs``; with the command, machine,
date and load average.

A shared machine's speed drifts over a half-hour run, so the ratio of the last night to night 3
is also measured in one sitting (``--recheck R``, default 3): the lake as it stood before night 3
and before the last night is kept (Parquet files hard-linked, the rest copied), and after the run
both nights run again on fresh copies, alternating, R times each; the medians give the ratio.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from _machine import commit, emit, machine


def timed(cmd: list[str], log: Path) -> tuple[float, float, int, str]:
    """(wall s, peak RSS GiB, exit code, stdout) of one command in its own process."""
    t0 = time.perf_counter()
    with open(log, "ab") as err:
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err)
        out = p.stdout.read().decode() if p.stdout else ""
        _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    return wall, ru.ru_maxrss / 2**20, os.waitstatus_to_exitcode(status), out


def copy_lake(src: Path, dst: Path) -> None:
    """A copy of a lake that the job can write to without touching ``src``: Parquet files (never
    rewritten in place) hard-linked, every other file copied."""
    if dst.exists():
        shutil.rmtree(dst)
    for d, _, files in os.walk(src):
        out = dst / Path(d).relative_to(src)
        out.mkdir(parents=True, exist_ok=True)
        for f in files:
            (os.link if f.endswith(".parquet") else shutil.copy2)(Path(d) / f, out / f)


def ensure_day(src: Path, day: dt.date, vehicles: int) -> Path:
    part = src / "drive_logs" / f"date={day.isoformat()}"
    if not part.is_dir():
        subprocess.run([sys.executable, "-m", "curation.cli", "synth", "--lake", str(src), "--vehicles", str(vehicles),
                        "--days", "1", "--start", day.isoformat(), "--seed", str(500 + day.day), "-q"], check=True)
    return part


def _commits(rows: list[dict]) -> str:
    """The code each night ran: 'commit X' or 'commits X (nights 1–4), Y (nights 5–25)'."""
    spans: list[list] = []
    for r in rows:
        c = r.get("commit") or commit()
        if spans and spans[-1][0] == c:
            spans[-1][2] = r["night"]
        else:
            spans.append([c, r["night"], r["night"]])
    if len(spans) == 1:
        return f"commit {spans[0][0]}"
    return "commits " + ", ".join(f"{c} (night{'s' if a != b else ''} {a}{f'–{b}' if a != b else ''})" for c, a, b in spans)


def _written(r: dict) -> str:
    """The summary rows the night wrote: all of them (a full write: first night, rebuild, or a
    whole-table compaction of the code before segments), or the changed ones appended and the
    segments compacted; '–' for runs from before the rows were appended."""
    n, k = r.get("rows_written"), r.get("segments_compacted")
    if n is None:
        return "–"
    if k is None:
        return f"all ({int(n):,})" if int(n) == r["micro_clusters"] else f"{int(n):,}"
    return f"{int(n):,}" + (f" ({int(k)} segment{'s' if k != 1 else ''} compacted)" if k else "")


def _median(xs: list[float]) -> float:
    xs = sorted(xs)
    return (xs[(len(xs) - 1) // 2] + xs[len(xs) // 2]) / 2 if xs else float("nan")


#: the steps of a night the recheck table shows: (row key, what it is)
STEPS = [("states_s", "states"), ("load_s", "summary load"), ("absorb_s", "absorb"), ("linkage_s", "linkage"),
         ("tags_s", "tags"), ("write_s", "commit"), ("compact_s", "of it, compaction"), ("cluster_s", "cluster step"),
         ("select_s", "select"), ("wall_s", "nightly wall"), ("rss_gib", "peak RSS GiB")]


def render_recheck(again: list[dict]) -> list[str]:
    """The one-sitting table: per night rechecked, the median of each step over the rounds."""
    nights = sorted({r["night"] for r in again})
    if len(nights) < 2:
        return []
    by = {n: [r for r in again if r["night"] == n] for n in nights}
    first, last = nights[0], nights[-1]
    med = {n: {k: _median([r[k] for r in by[n]]) for k, _ in STEPS} for n in nights}
    load = [r["load"] for r in again]
    walls = {n: " / ".join(f"{r['wall_s']:.1f}" for r in by[n]) for n in nights}
    lines = [
        "", f"## Night {last} against night {first} in one sitting", "",
        f"After the run, night {first} and night {last} ran again on copies of the lake as it stood before each, "
        f"alternating, {len(by[first])} times each (load {min(load):.1f}–{max(load):.1f}): walls "
        + "; ".join(f"night {n} {walls[n]} s" for n in nights)
        + f". Ratio of the medians: night {last} / night {first} = **{med[last]['wall_s'] / med[first]['wall_s']:.2f}×**.",
        "", "| step (median s) | " + " | ".join(f"night {n}" for n in nights) + " |",
        "|---|" + "---:|" * len(nights),
    ]
    lines += [f"| {what} | " + " | ".join(f"{med[n][k]:.2f}" for n in nights) + " |" for k, what in STEPS]
    return lines


def render(rows: list[dict], nights: int, config: Path, again: list[dict] | None = None) -> list[str]:
    """The markdown result of the nights in ``rows`` (load averages from the rows)."""
    load = [r["load"] for r in rows]
    n3 = rows[2]["wall_s"] if len(rows) >= 3 else float("nan")
    last = rows[-1]
    lines = [
        f"# Streaming: {len(rows)} nights of a growing lake"
        + (f" ({nights} planned; the rest had not run when this table was written)" if len(rows) < nights else ""),
        "",
        f"Command: `python benchmarks/bench_streaming.py --nights {nights}` (config {config}); machine: {machine()}; "
        f"{_commits(rows)}; {dt.date.today().isoformat()}; load average at the nights' starts "
        f"{min(load):.1f}–{max(load):.1f} (median {sorted(load)[len(load) // 2]:.1f}).",
        "",
        "Each night: one new simulated fleet-day (`curation synth --vehicles 50 --days 1`), `curation nightly` in its own "
        "process, then that night's selection recorded as annotated (`curation labels add`). Wall and peak RSS are the "
        "nightly process's own.",
        "",
        f"Summary: peak RSS max {max(r['rss_gib'] for r in rows):.2f} GiB; slowest night {max(r['wall_s'] for r in rows):.0f} s; "
        f"night {last['night']} / night 3 = {last['wall_s'] / n3:.2f}× within the run"
        + (" (the machine's speed drifts over a run: the ratio in one sitting is below)" if again else "")
        + f"; {last['states']:,} states in the lake at the end.",
        "",
        "| night | states in the lake | new | nightly wall s | peak RSS GiB | states s | cluster s (absorb / linkage) | select s "
        "| mode | micro-clusters | summary rows written | linkage points | τ-pairs | clusters | resolution | labels add s | load |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['night']}{' *' if r.get('note') else ''} | {r['states']:,} | {r['new_states']:,} | {r['wall_s']:.0f} | {r['rss_gib']:.2f} | {r['states_s']:.0f} "
            f"| {r['cluster_s']:.0f} ({r['absorb_s']:.0f} / {r['linkage_s']:.0f}) | {r['select_s']:.0f} | {r['mode']} "
            f"| {r['micro_clusters']:,} | {_written(r)} | {r['linkage_points'] or 0:,} | {r['pairs'] or 0:,} | {r['clusters']:,} "
            f"| {r['resolution']} "
            f"| {r['labels_s']:.0f} | {r['load']} |")
    notes = sorted({r["note"] for r in rows if r.get("note")})
    lines += ["", *[f"\\* {n}." for n in notes]] if notes else []
    return lines + render_recheck(again or [])


def night(cli: list[str], lake: Path, config: Path, log: Path, n: int, day: dt.date, labels: bool) -> dict:
    """Night ``n`` on ``lake`` (its date's drive logs in place): ``curation nightly`` timed in its
    own process, its counts and timings from ``runs``, then (``labels``) the selection recorded as
    annotated, also timed."""
    from curation.lake import Lake

    load = os.getloadavg()[0]
    wall, rss, rc, out = timed([*cli, "nightly", "--lake", str(lake), "--config", str(config), "-q", "--json"], log)
    if rc not in (0, 3):
        raise SystemExit(f"night {n}: curation nightly exited {rc} (see {log})")
    summary = json.loads(out.strip().splitlines()[-1])
    runs = {r["command"]: r for r in Lake(lake).read("runs").to_pylist() if r["run_id"] == summary["run_id"]}
    cl = runs.get("cluster") or {}
    cc = json.loads(cl.get("counts") or "{}")
    ct = json.loads(cl.get("timings") or "{}")
    st = json.loads((runs.get("states") or {}).get("timings") or "{}")
    se = json.loads((runs.get("select") or {}).get("timings") or "{}")
    manifest = (summary.get("steps", {}).get("select") or {}).get("manifest")
    lw = lr = 0.0
    if manifest and labels:
        lw, lr, rc, _ = timed([*cli, "labels", "add", "--lake", str(lake), "--manifest", manifest, "-q"], log)
        if rc != 0:
            raise SystemExit(f"night {n}: curation labels add exited {rc} (see {log})")
    return {
        "night": n, "date": day.isoformat(), "states": cc.get("states"), "new_states": cc.get("new_states"),
        "wall_s": round(wall, 1), "rss_gib": round(rss, 2), "labels_s": round(lw, 1), "labels_rss_gib": round(lr, 2),
        "mode": json.loads(cl.get("params") or "{}").get("mode"), "micro_clusters": cc.get("micro_clusters"),
        "clusters": cc.get("clusters"), "exact": cc.get("exact"), "resolution": cc.get("resolution"),
        "linkage_points": (cc.get("linkage") or {}).get("macro_points"), "pairs": (cc.get("linkage") or {}).get("pairs"),
        "states_s": round(st.get("total_s", 0.0), 1), "cluster_s": round(ct.get("total_s", 0.0), 1),
        "absorb_s": round(ct.get("absorb_s", 0.0), 1), "linkage_s": round(ct.get("cluster_s", 0.0), 1),
        "select_s": round(se.get("total_s", 0.0), 1), "load": round(load, 1), "commit": commit(),
        "rows_written": ct.get("summary_rows_written"), "load_s": round(ct.get("load_s", 0.0), 1),
        "tags_s": round(ct.get("tags_s", 0.0), 1), "write_s": round(ct.get("write_s", 0.0), 1),
        "segments_compacted": ct.get("segments_compacted"), "compact_s": round(ct.get("compact_s", 0.0), 1),
    }


def recheck(cli: list[str], kept: dict[int, Path], src: Path, start: dt.date, config: Path, log: Path,
            rounds: int) -> list[dict]:
    """Nights ``kept`` (night -> the lake before it) run again ``rounds`` times each on fresh
    copies, alternating: their walls in one sitting."""
    out = []
    for k in range(rounds):
        for n, before in sorted(kept.items()):
            day = start + dt.timedelta(days=n - 1)
            lake = before.parent / f"{before.name}-run"
            copy_lake(before, lake)
            part = src / "drive_logs" / f"date={day.isoformat()}"
            subprocess.run(["cp", "-al", str(part), str(lake / "drive_logs" / part.name)], check=True)
            row = night(cli, lake, config, log, n, day, labels=False)
            row["round"] = k + 1
            out.append(row)
            print(json.dumps(row), flush=True)
            shutil.rmtree(lake)
    return out


def _load_json(path: Path) -> tuple[list[dict], list[dict]]:
    """(the nights, the recheck runs) of a ``--json-out`` file (a bare list: nights only)."""
    got = json.loads(path.read_text())
    return (got, []) if isinstance(got, list) else (got["nights"], got.get("recheck", []))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", type=Path, default=Path(".bench/fleet"))
    ap.add_argument("--lake", type=Path, default=Path(".bench/streaming-lake"))
    ap.add_argument("--nights", type=int, default=25)
    ap.add_argument("--start", type=dt.date.fromisoformat, default=dt.date(2024, 1, 1))
    ap.add_argument("--vehicles", type=int, default=50)
    ap.add_argument("--config", type=Path, default=Path("benchmarks/streaming.toml"))
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--json-out", type=Path, default=None, help="also write the per-night rows as JSON")
    ap.add_argument("--recheck", type=int, default=3, metavar="R",
                    help="after the run, night 3 and the last night again R times each, alternating (0: none)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the nights of --json-out on the existing --lake (an interrupted run)")
    ap.add_argument("--from-json", type=Path, default=None,
                    help="only render the table of the rows in this file (a run's --json-out, finished or not)")
    a = ap.parse_args()
    if a.from_json:
        rows, again = _load_json(a.from_json)
        emit(render(rows, a.nights, a.config, again), a.out)
        return
    log = a.lake.parent / (a.lake.name + ".log")
    rows: list[dict] = []
    if a.resume and a.json_out and a.json_out.exists():
        rows, _ = _load_json(a.json_out)
    else:
        if a.lake.exists():
            shutil.rmtree(a.lake)
        (a.lake / "drive_logs").mkdir(parents=True)
        log.write_text("")
    cli = [sys.executable, "-m", "curation.cli"]
    kept = {n: a.lake.parent / f"{a.lake.name}-before{n}" for n in sorted({3, a.nights}) if a.recheck and n <= a.nights}
    for i in range(len(rows), a.nights):
        day = a.start + dt.timedelta(days=i)
        part = ensure_day(a.src, day, a.vehicles)
        resumed = (a.lake / "drive_logs" / part.name).exists()
        if i + 1 in kept and not resumed:
            copy_lake(a.lake, kept[i + 1])
        if not resumed:
            subprocess.run(["cp", "-al", str(part), str(a.lake / "drive_logs" / part.name)], check=True)
        row = night(cli, a.lake, a.config, log, i + 1, day, labels=True)
        if resumed:     # the night's date was there: an interrupted night finished by this run
            row["note"] = "finished an interrupted night (its states and clustering ran before)"
        rows.append(row)
        print(json.dumps(row), flush=True)
        if a.json_out:
            a.json_out.write_text(json.dumps({"nights": rows}, indent=1))
    again = recheck(cli, {n: k for n, k in kept.items() if k.exists()}, a.src, a.start, a.config, log, a.recheck)
    if a.json_out:
        a.json_out.write_text(json.dumps({"nights": rows, "recheck": again}, indent=1))
    emit(render(rows, a.nights, a.config, again), a.out)


if __name__ == "__main__":
    main()
