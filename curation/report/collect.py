"""The numbers behind each section of the report, as plain Python values (no drawing here).

Everything that can be a query is one (``sql/report/``, ``sql/views/``), run on an in-memory
DuckDB over the tables read once; sampling uses a seeded generator, so the same lake and seed give
the same page.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation import sqlfiles
from curation.lake import Lake
from curation.report.config import ReportConfig
from curation.report.data import (
    Runs,
    futures_of,
    labeled_ids,
    selection_run,
    selection_summary,
    split_state_id,
    states_with_tags,
)

#: selection reasons (SPEC §6) in display order
REASONS: tuple[str, ...] = ("novel_cluster", "novel_singleton", "familiar", "random_fill")
#: test-state strata the experiment scores (``<metric>_<stratum>``), in display order
STRATA: tuple[str, ...] = ("unseen", "rare", "mid", "common", "balanced")


@dataclass
class MapData:
    """Per drive-log date: sampled states, the selected states, and the decimated log paths."""

    dates: list[str]
    states: dict[str, dict[str, np.ndarray]]  # date → x, y, novelty (NaN: unscored), novel, cluster
    selected: dict[str, dict[str, Any]]  # date → x, y (float32 arrays), reason, state_id (lists)
    paths: dict[str, dict[str, np.ndarray]]  # date → x, y (float32) with a NaN vertex between logs / gaps
    drawn: int = 0
    total: int = 0
    selected_drawn: int = 0
    selected_total: int = 0
    path_step: int = 1
    scored: bool = False  # any novelty value (False on a lake without labels)


@dataclass
class BrowserItem:
    """One cluster (or novel singleton) of the browser."""

    cluster_id: int
    size: int
    n_labeled: int
    labeled_share: float
    is_singleton: bool
    is_novel: bool
    novelty: float | None
    first_date: str
    last_date: str
    n_selected: int
    futures: dict[str, list[np.ndarray]] = field(default_factory=dict)  # group → (12, 2) paths
    drawn_members: int = 0
    sizes: list[tuple[str, int, int]] = field(default_factory=list)  # (date, size, cumulative)
    selected: list[dict[str, Any]] = field(default_factory=list)  # log, time, reason, state_id


@dataclass
class ReportData:
    lake: str
    run_id: str
    generated_at: str
    config: ReportConfig
    n_states: int = 0
    n_clustered: int = 0
    n_clusters: int = 0
    n_singletons: int = 0
    n_labeled: int = 0
    n_exact: int | None = None  # clustered states whose cluster is marked exact (None: not recorded)
    dates: list[str] = field(default_factory=list)
    sel_run: str | None = None
    map: MapData | None = None
    clusters: list[BrowserItem] = field(default_factory=list)
    singletons: list[BrowserItem] = field(default_factory=list)
    browser_note: str = ""
    selection: dict[str, Any] = field(default_factory=dict)
    selection_runs: list[dict[str, Any]] = field(default_factory=list)
    nights: list[dict[str, Any]] = field(default_factory=list)
    coverage: list[dict[str, Any]] = field(default_factory=list)
    metrics: list[dict[str, Any]] = field(default_factory=list)
    runs: Runs | None = None
    quarantine: list[dict[str, Any]] = field(default_factory=list)
    quarantine_examples: dict[tuple[str, str], list[dict[str, Any]]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    sampling: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)


def collect(lake: Lake, run_id: str, runs: Runs, cfg: ReportConfig) -> ReportData:
    """Read the lake once and compute every section's numbers."""
    import time

    rd = ReportData(lake=str(lake.root), run_id=run_id, config=cfg,
                    generated_at=f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC", runs=runs)
    rng = np.random.default_rng(cfg.seed)
    t0 = time.perf_counter()
    st = states_with_tags(lake)
    labeled = pc.is_in(st.column("state_id"), value_set=labeled_ids(lake))
    st = st.append_column("labeled", labeled)
    selections = lake.read("selections")
    rd.sel_run = selection_run(lake, run_id, selections)
    picked = selections.filter(pc.equal(selections.column("run_id"), rd.sel_run)) if rd.sel_run \
        else selections.slice(0, 0)
    rd.timings["read_s"] = time.perf_counter() - t0

    con = duckdb.connect(":memory:")
    try:
        con.register("states", st)
        con.register("picked", picked.select(["state_id", "reason"]))
        con.register("state_labels", st.select(["cluster_id", "labeled"]))
        con.register("selections", selections)
        rd.n_states = st.num_rows
        rd.n_clustered = st.num_rows - st.column("cluster_id").null_count
        rd.n_labeled = int(pc.sum(pc.cast(labeled, pa.int64())).as_py() or 0)
        if "cluster_exact" in st.column_names:
            rd.n_exact = int(pc.sum(pc.cast(pc.fill_null(st.column("cluster_exact"), False), pa.int64())).as_py() or 0)
        t0 = time.perf_counter()
        clusters = con.sql(sqlfiles.load("report/clusters")).to_arrow_table()
        rd.n_clusters = clusters.num_rows
        rd.n_singletons = int(pc.sum(pc.cast(clusters.column("is_singleton"), pa.int64())).as_py() or 0)
        rd.nights = _rows(con, "report/nights")
        rd.dates = [r["date"].isoformat() for r in rd.nights]
        rd.coverage = _rows(con, "views/labeled_coverage") if rd.n_clustered else []
        rd.selection_runs = _rows(con, "views/selections_per_run") if selections.num_rows else []
        rd.timings["queries_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        rd.map = _map(con, st, picked, cfg, rng)
        rd.timings["map_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        _browser(lake, con, st, clusters, picked, cfg, rng, rd)
        rd.timings["browser_s"] = time.perf_counter() - t0
    finally:
        con.close()
    rd.selection = _selection(lake, runs, rd.sel_run, picked)
    rd.metrics = lake.read("metrics").sort_by([("created_at", "ascending"), ("run_id", "ascending")]).to_pylist()
    _quarantine(lake, cfg, rd)
    rd.warnings = warnings(rd, runs, run_id)
    rd.sampling = _sampling_lines(rd)
    return rd


def _rows(con: duckdb.DuckDBPyConnection, name: str, **variables: Any) -> list[dict[str, Any]]:
    for k, v in variables.items():
        con.execute(f"SET VARIABLE {k} = ?", [v])  # the name is ours, the value is bound
    return con.sql(sqlfiles.load(name)).to_arrow_table().to_pylist()


# ---- where ------------------------------------------------------------------------------------------
def _map(con: duckdb.DuckDBPyConnection, st: pa.Table, picked: pa.Table, cfg: ReportConfig,
         rng: np.random.Generator) -> MapData:
    n = st.num_rows
    take = np.sort(rng.choice(n, size=cfg.map_states, replace=False)) if n > cfg.map_states else np.arange(n)
    sub = st.select(["date", "x", "y", "novelty", "is_novel", "cluster_id"]).take(pa.array(take, pa.int64()))
    date = np.asarray([d.isoformat() for d in sub.column("date").to_pylist()])
    x = _f32(sub.column("x"))
    y = _f32(sub.column("y"))
    nov = _f32(sub.column("novelty"))
    novel = np.asarray(sub.column("is_novel").fill_null(False).to_numpy(zero_copy_only=False), bool)
    cid = np.asarray(sub.column("cluster_id").fill_null(-1).to_numpy(zero_copy_only=False), np.int64)
    dates = sorted({d.isoformat() for d in pc.unique(st.column("date")).to_pylist()})
    states = {d: {"x": x[date == d], "y": y[date == d], "novelty": nov[date == d], "novel": novel[date == d],
                  "cluster": cid[date == d]} for d in dates}

    sel: dict[str, dict[str, Any]] = {d: {"x": [], "y": [], "reason": [], "state_id": []} for d in dates}
    sel_total = picked.num_rows
    if sel_total:
        ids = picked.column("state_id")
        if sel_total > cfg.map_selected:
            ids = ids.take(pa.array(np.sort(rng.choice(sel_total, cfg.map_selected, replace=False))))
        rows = st.filter(pc.is_in(st.column("state_id"), value_set=ids.combine_chunks()))
        reason = dict(zip(picked.column("state_id").to_pylist(), picked.column("reason").to_pylist(), strict=True))
        for r in rows.select(["state_id", "date", "x", "y"]).to_pylist():
            s = sel[r["date"].isoformat()]
            s["x"].append(r["x"])
            s["y"].append(r["y"])
            s["reason"].append(reason[r["state_id"]])
            s["state_id"].append(r["state_id"])
    for s in sel.values():
        s["x"] = np.asarray(s["x"], np.float32)
        s["y"] = np.asarray(s["y"], np.float32)
    step = max(1, math.ceil(n / cfg.path_points))
    paths = _paths(con, step, dates)
    return MapData(dates=dates, states=states, selected=sel, paths=paths, drawn=len(take), total=n,
                   selected_drawn=sum(len(s["x"]) for s in sel.values()), selected_total=sel_total,
                   path_step=step, scored=bool(np.isfinite(nov).any()))


def _paths(con: duckdb.DuckDBPyConnection, step: int, dates: list[str]) -> dict[str, dict[str, np.ndarray]]:
    """Every ``step``-th keyframe of each log (and its last), broken (a NaN vertex) between logs and
    at gaps longer than the step."""
    con.execute("SET VARIABLE step = ?", [step])
    t = con.sql(sqlfiles.load("report/paths")).to_arrow_table()
    out = {d: {"x": np.zeros(0, np.float32), "y": np.zeros(0, np.float32)} for d in dates}
    if t.num_rows == 0:
        return out
    d = np.asarray([v.isoformat() for v in t.column("date").to_pylist()])
    log = np.asarray(t.column("log_id").to_pylist(), dtype=object)
    ts = np.asarray(t.column("timestamp_us").to_numpy(), np.int64)
    x = _f32(t.column("x"))
    y = _f32(t.column("y"))
    max_gap_us = max(5_000_000, 2 * step * 500_000)
    brk = np.r_[False, (log[1:] != log[:-1]) | (np.diff(ts) > max_gap_us) | (d[1:] != d[:-1])]
    # a NaN vertex before every break: plotly draws no line through it
    at = np.flatnonzero(brk)
    x = np.insert(x, at, np.nan)
    y = np.insert(y, at, np.nan)
    d = np.insert(d, at, d[at])
    for day in dates:
        keep = d == day
        xs, ys = x[keep], y[keep]
        if len(xs) and np.isnan(xs[0]):  # the break that starts this date's first log
            xs, ys = xs[1:], ys[1:]
        out[day] = {"x": xs, "y": ys}
    return out


def _f32(col: pa.ChunkedArray) -> np.ndarray:
    return np.asarray(col.to_numpy(zero_copy_only=False), np.float64).astype(np.float32)


# ---- what -------------------------------------------------------------------------------------------
def _browser(lake: Lake, con: duckdb.DuckDBPyConnection, st: pa.Table, clusters: pa.Table, picked: pa.Table,
             cfg: ReportConfig, rng: np.random.Generator, rd: ReportData) -> None:
    if clusters.num_rows == 0:
        rd.browser_note = "no clusters yet: run `curation cluster` (or the nightly job)"
        return
    c = clusters.to_pydict()
    single = np.asarray(c["is_singleton"], bool)
    size = np.asarray(c["size"], np.int64)
    share = np.asarray(c["labeled_share"], np.float64)
    nsel = np.asarray(c["n_selected"], np.int64)
    novel = np.asarray([bool(v) for v in c["is_novel"]], bool)
    nov = np.asarray([np.nan if v is None else v for v in c["novelty"]], np.float64)
    cid = np.asarray(c["cluster_id"], np.int64)
    nov_key = np.where(np.isfinite(nov), nov, -1.0)

    def top(mask: np.ndarray, *keys: np.ndarray, n: int) -> list[int]:
        idx = np.flatnonzero(mask)
        order = np.lexsort(tuple(-kk[idx] for kk in reversed(keys))) if len(idx) else idx
        return idx[order][:n].tolist()

    per = cfg.browser_per_order
    multi = ~single
    chosen = dict.fromkeys(
        top(multi, size, n=per) + top(multi & novel, nov_key, size, n=per)
        + top(multi & (share > 0), share, size, n=per) + top(multi & (nsel > 0), nsel, size, n=per))
    singles = dict.fromkeys(top(single & novel, nov_key, nsel, n=cfg.browser_singletons)
                            + top(single & (nsel > 0) & novel, nsel, n=cfg.browser_singletons))
    n_multi = int(multi.sum())
    n_novel_single = int((single & novel).sum())
    rd.browser_note = (f"{len(chosen):,} of {n_multi:,} clusters (the {per} largest, most novel, most labeled and "
                       f"most selected) and {len(singles):,} of {n_novel_single:,} novel singletons; up to "
                       f"{cfg.members_per_cluster} member futures drawn per cluster")

    def item(i: int) -> BrowserItem:
        return BrowserItem(cluster_id=int(cid[i]), size=int(size[i]), n_labeled=int(c["n_labeled"][i]),
                           labeled_share=float(share[i]), is_singleton=bool(single[i]), is_novel=bool(novel[i]),
                           novelty=None if not np.isfinite(nov[i]) else float(nov[i]),
                           first_date=c["first_date"][i].isoformat(), last_date=c["last_date"][i].isoformat(),
                           n_selected=int(nsel[i]))

    items = [item(i) for i in chosen]
    sitems = [item(i) for i in singles]
    everything = {it.cluster_id: it for it in items + sitems}
    if not everything:
        return
    ids = pa.array(sorted(everything), pa.int64())
    con.register("shown", pa.table({"cluster_id": ids}))
    members = st.select(["state_id", "cluster_id", "labeled"]).filter(pc.is_in(st.column("cluster_id"), value_set=ids))
    sel_ids = picked.column("state_id").combine_chunks()
    is_sel = np.asarray(pc.is_in(members.column("state_id"), value_set=sel_ids).to_numpy(zero_copy_only=False), bool)
    is_lab = np.asarray(members.column("labeled").to_numpy(zero_copy_only=False), bool)
    cl = np.asarray(members.column("cluster_id").to_numpy(), np.int64)
    keep, cat = draw_members(cl, is_sel, is_lab, cfg.members_per_cluster, rng)
    sid = members.column("state_id").take(pa.array(keep, pa.int64())).to_pylist()
    fut = futures_of(lake, sid)
    group = np.asarray(["selected", "labeled", "members"])[cat[keep]]
    for s_id, c_id, g in zip(sid, cl[keep].tolist(), group.tolist(), strict=True):
        it = everything[c_id]
        if s_id in fut:
            it.futures.setdefault(g, []).append(fut[s_id])
            it.drawn_members += 1
    reason = dict(zip(picked.column("state_id").to_pylist(), picked.column("reason").to_pylist(), strict=True))
    chosen_sel = members.filter(pa.array(is_sel))
    rows = sorted(zip(chosen_sel.column("cluster_id").to_pylist(), chosen_sel.column("state_id").to_pylist(),
                      strict=True), key=lambda r: (r[0], split_state_id(r[1])[1], r[1]))
    for c_id, s_id in rows:
        it = everything[c_id]
        if len(it.selected) < cfg.selected_per_cluster:
            log_id, ts = split_state_id(s_id)
            it.selected.append({"state_id": s_id, "log_id": log_id, "time": _utc(ts), "reason": reason[s_id]})
    for r in _rows(con, "report/cluster_sizes_by_date"):
        everything[r["cluster_id"]].sizes.append((r["date"].isoformat(), int(r["size"]), int(r["cumulative"])))
    rd.clusters = items
    rd.singletons = sitems


def draw_members(cluster: np.ndarray, selected: np.ndarray, labeled: np.ndarray, cap: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Which members of each cluster to draw: up to ``cap`` per cluster, of which up to a quarter
    selected and a quarter labeled (random among them), the rest random among the others.

    cluster, selected, labeled: (n,) per member. Returns (indices drawn (m,), category (n,):
    0 selected, 1 labeled (not selected), 2 other).
    """
    n = len(cluster)
    cat = np.where(selected, 0, np.where(labeled, 1, 2)).astype(np.int64)
    if n == 0:
        return np.zeros(0, np.int64), cat
    r = rng.random(n)
    quarter = max(1, cap // 4)
    order = np.lexsort((r, cat, cluster))
    key = cluster[order] * 3 + cat[order]
    start = np.r_[0, np.flatnonzero(key[1:] != key[:-1]) + 1]
    rank = np.arange(n) - np.repeat(start, np.diff(np.r_[start, n]))
    first = np.zeros(n, bool)
    first[order] = (cat[order] < 2) & (rank < quarter)
    ids, inv = np.unique(cluster, return_inverse=True)
    room = cap - np.bincount(inv, weights=first, minlength=len(ids)).astype(np.int64)
    rest = np.flatnonzero(~first)
    order2 = rest[np.lexsort((r[rest], cluster[rest]))]
    c2 = cluster[order2]
    start2 = np.r_[0, np.flatnonzero(c2[1:] != c2[:-1]) + 1] if len(c2) else np.zeros(0, np.int64)
    rank2 = np.arange(len(c2)) - np.repeat(start2, np.diff(np.r_[start2, len(c2)])) if len(c2) else start2
    fill = order2[rank2 < room[inv[order2]]]
    return np.sort(np.r_[np.flatnonzero(first), fill]), cat


def _utc(ts_us: int) -> str:
    return dt.datetime.fromtimestamp(ts_us / 1e6, dt.UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-5]


# ---- why and how much -------------------------------------------------------------------------------
def _selection(lake: Lake, runs: Runs, sel_run: str | None, picked: pa.Table) -> dict[str, Any]:
    """The report's selection: counts by reason, α, β, budget and the candidates it had."""
    if sel_run is None:
        return {}
    summary = selection_summary(lake, runs, sel_run)
    reasons = picked.column("reason").to_pylist()
    cids = picked.column("cluster_id").to_pylist()
    by_reason = {r: reasons.count(r) for r in REASONS}
    reached = {r: len({c for c, rr in zip(cids, reasons, strict=True) if rr == r}) for r in REASONS}
    first = picked.slice(0, 1).to_pylist()[0] if picked.num_rows else {}
    counts = summary.get("counts", {})
    cands = {c["kind"]: c for c in summary.get("candidates", [])}
    kinds = []
    for kind in ("novel_cluster", "novel_singleton", "familiar"):
        cand = cands.get(kind, {})
        kinds.append({"kind": kind, "clusters": cand.get("clusters"), "states": cand.get("states"),
                      "unlabeled": cand.get("unlabeled_states"), "capacity": cand.get("capacity"),
                      "reached": reached[kind], "selected": by_reason[kind]})
    return {
        "run_id": sel_run, "selected": picked.num_rows, "by_reason": by_reason, "kinds": kinds,
        "alpha": summary.get("alpha", first.get("alpha")), "beta": summary.get("beta", first.get("beta")),
        "budget": summary.get("budget", first.get("budget")), "seed": summary.get("seed", first.get("seed")),
        "novel_target": counts.get("novel_target"), "familiar_target": counts.get("familiar_target"),
        "random_fill": by_reason["random_fill"], "candidates_known": bool(cands),
        "excluded_test_states": counts.get("excluded_test_states"), "segments": summary.get("segments"),
        "segment_seconds": summary.get("segment_seconds"),
    }


def metric_stratum(metric: str) -> tuple[str, str | None]:
    """``"minADE_5_rare"`` → ``("minADE_5", "rare")``; a plain metric has no stratum."""
    base, _, tail = metric.rpartition("_")
    return (base, tail) if base and tail in STRATA else (metric, None)


# ---- health -----------------------------------------------------------------------------------------
def _quarantine(lake: Lake, cfg: ReportConfig, rd: ReportData) -> None:
    q = lake.read("quarantine")
    if q.num_rows == 0:
        return
    con = duckdb.connect(":memory:")
    try:
        con.register("quarantine", q)
        rd.quarantine = _rows(con, "report/quarantine")
        for r in _rows(con, "report/quarantine_examples", examples=cfg.quarantine_examples):
            rd.quarantine_examples.setdefault((r["stage"], r["reason"]), []).append(r)
    finally:
        con.close()


def warnings(rd: ReportData, runs: Runs, run_id: str) -> list[str]:
    """What a reader should know before trusting the page (approximate clustering, gaps, failures)."""
    out: list[str] = []
    for r in runs.rows:
        if r["run_id"] == run_id and r["status"] == "failed":
            out.append(f"{r['command']} of run {run_id} failed: {r.get('error') or 'no error recorded'}")
    cl = [r for r in runs.by_command("cluster") if r["run_id"] <= run_id] or runs.by_command("cluster")
    if cl:
        last = cl[-1]
        counts = last["counts"]
        engine = counts.get("engine") or {}
        rep = engine.get("recluster_report") or engine
        states = counts.get("states") or counts.get("clustered_states") or 0
        exact = counts.get("exact_states")
        if counts.get("exact") is False:  # the streaming summary (decision 0018) was coarsened
            out.append(
                f"clustering run {last['run_id']} took the approximate path: {states:,} states summarised as "
                f"{counts.get('micro_clusters', 0):,} micro-clusters ({counts.get('resolution', 'coarsened')}); its "
                "clusters are average linkage over that summary, not exact UPGMA over every state"
                + (f"; {rd.n_exact:,} of {rd.n_clustered:,} clustered states ({rd.n_exact / rd.n_clustered:.1%}) are "
                   "in clusters marked exact" if rd.n_clustered and rd.n_exact is not None else ""))
        if rep.get("scale_mode"):
            out.append(
                f"clustering run {last['run_id']} took the approximate path (scale mode, {rep.get('n', states):,} "
                f"states in {rep.get('points', 0):,} weighted points): on lakes where exact clustering fits, this "
                "path agreed with exact UPGMA at ARI 0.94–0.98 (docs/benchmarks/clustering.md)")
        if exact is not None and states:
            share = exact / states
            if share < 1:
                out.append(f"clustering run {last['run_id']}: {exact:,} of {states:,} states ({share:.1%}) have a "
                           "cluster guaranteed equal to exact UPGMA over the whole lake; the rest are estimates "
                           "(agreement estimate: at least that share of states placed exactly)")
    else:
        out.append("no clustering run recorded in the runs table")
    if rd.n_states and rd.n_clustered < rd.n_states:
        out.append(f"{rd.n_states - rd.n_clustered:,} of {rd.n_states:,} states have no cluster yet")
    if rd.n_labeled == 0 and rd.n_clustered:
        out.append("nothing is labeled yet: every state is novel by definition (SPEC §5), so novelty scores are "
                   "empty; the nights chart counts the clusters each night brought instead")
    s = rd.selection
    if s.get("random_fill"):
        out.append(f"selection {s['run_id']}: {s['random_fill']:,} states were random fill (a phase ran out of "
                   "candidates)")
    if rd.quarantine:
        rows = sum(int(q["rows"] or 0) for q in rd.quarantine)
        out.append(f"{rows:,} drive-log rows are in quarantine ({len(rd.quarantine)} reason(s), see below)")
    failed = [r for r in runs.rows if r["status"] == "failed"]
    if failed:
        out.append(f"{len(failed)} failed run record(s); the newest: {failed[-1]['command']} {failed[-1]['run_id']}")
    return out


def _sampling_lines(rd: ReportData) -> list[str]:
    m = rd.map
    out = []
    if m is not None:
        out.append(f"map: {m.drawn:,} of {m.total:,} states drawn (uniform random, seed {rd.config.seed})"
                   + (f"; {m.selected_drawn:,} of {m.selected_total:,} selected states marked" if m.selected_total
                      else ""))
        out.append("map paths: " + ("every keyframe of each log" if m.path_step == 1 else
                                    f"every {_ordinal(m.path_step)} keyframe of each log ({m.path_step * 0.5:g} s apart)"))
    if rd.browser_note:
        out.append("cluster browser: " + rd.browser_note)
    out.append("counts, coverage, selection and metrics: every state, not sampled")
    return out


def _ordinal(n: int) -> str:
    """2 → "2nd", 11 → "11th", 23 → "23rd"."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"
