"""``curation report``: one self-contained HTML page per run, with the pictures people look at.

- a gallery of randomly chosen clusters' future paths (like Figure 2 of the paper);
- a gallery of novel singletons;
- novelty and cluster count over time (per drive-log date);
- the selection of the run by reason;
- the latest retraining metrics (when a ``metrics`` table exists);
- the run records (stages, counts, timings).

Figures are matplotlib PNGs embedded as data URIs, so the page can be mailed or archived alone.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import io
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.errors import LakeError
from curation.lake import Lake, Location, join, location, parent_of

log = logging.getLogger(__name__)


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _paths_grid(groups: list[tuple[str, np.ndarray]], cols: int, color: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = max(1, int(np.ceil(len(groups) / cols)))
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.5 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (title, paths) in zip(axes.ravel(), groups, strict=False):
        ax.axis("on")
        for p in paths:
            ax.plot(np.r_[0, p[:, 0]], np.r_[0, p[:, 1]], color=color, alpha=0.35, lw=1)
        ax.plot(0, 0, "k.", ms=4)
        ax.set_title(title, fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=6)
    fig.suptitle("future paths, vehicle frame (m): forward →, left ↑", fontsize=9)
    fig.tight_layout()
    return _png(fig)


def _fut(t: pa.Table) -> np.ndarray:
    n = t.num_rows
    return np.asarray(t.column("fut_xy").combine_chunks().flatten().flatten()).reshape(n, 12, 2)


def build_report(lake: Lake | str, run_id: str | None = None, out: Path | str | None = None,
                 seed: int = 0) -> Location:
    """Write ``<lake>/reports/<run_id>/report.html`` (or ``out``) and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lake = lake if isinstance(lake, Lake) else Lake(lake)
    if not lake.has_table("trajectory_states"):
        raise LakeError(f"no trajectory_states in {lake.root}: nothing to report", lake=str(lake.root))
    runs = lake.read("runs").sort_by("started_at")
    run_rows = runs.to_pylist()
    if run_id is None:
        run_id = run_rows[-1]["run_id"] if run_rows else "latest"
    elif not any(r["run_id"] == run_id for r in run_rows):
        raise LakeError(f"no run {run_id!r} in {lake.root}/tables/runs", lake=str(lake.root), table="runs")
    rng = np.random.default_rng(seed)
    from curation.tagged import tagged_states

    st = tagged_states(lake, columns=["state_id", "date", "cluster_id", "cluster_size", "is_singleton",
                                                 "is_novel", "novelty", "fut_xy"])
    sections: list[str] = []

    # clusters gallery
    clustered = st.filter(pc.is_valid(st.column("cluster_id")))
    if clustered.num_rows:
        multi = clustered.filter(pc.greater(clustered.column("cluster_size"), 1))
        cids = np.unique(multi.column("cluster_id").to_numpy()) if multi.num_rows else np.array([], np.int64)
        pick = rng.choice(cids, size=min(12, len(cids)), replace=False) if len(cids) else []
        groups = []
        for c in sorted(int(x) for x in pick):
            members = multi.filter(pc.equal(multi.column("cluster_id"), c))
            fut = _fut(members)
            if len(fut) > 40:
                fut = fut[rng.choice(len(fut), 40, replace=False)]
            groups.append((f"cluster {c} ({members.num_rows} states)", fut))
        if groups:
            sections.append(f'<h2>12 random clusters</h2><img src="{_paths_grid(groups, 4, "tab:blue")}">')
        novel_single = clustered.filter(pc.and_(pc.fill_null(clustered.column("is_singleton"), False),
                                                pc.fill_null(clustered.column("is_novel"), False)))
        if novel_single.num_rows:
            idx = rng.choice(novel_single.num_rows, size=min(20, novel_single.num_rows), replace=False)
            sub = novel_single.take(pa.array(np.sort(idx)))
            fut = _fut(sub)
            # state ids are "{log_id}@{timestamp_us}" and a log id may contain '@': split on the last one
            groups = [(f"{sid.rpartition('@')[0]}\n@{int(sid.rpartition('@')[2]) // 1_000_000}", fut[i : i + 1])
                      for i, sid in enumerate(sub.column("state_id").to_pylist())]
            sections.append(f'<h2>20 random novel singletons</h2><img src="{_paths_grid(groups, 5, "tab:red")}">')

    # over time
    import duckdb

    con = duckdb.connect()
    con.register("st", st.drop_columns(["fut_xy"]))
    per_day = con.sql(
        "SELECT date, count(*) AS states, count(DISTINCT cluster_id) AS clusters, "
        "avg(CASE WHEN is_novel THEN 1 ELSE 0 END) AS novel_share, avg(novelty) AS mean_novelty "
        "FROM st GROUP BY date ORDER BY date").to_arrow_table().to_pylist()
    if per_day:
        fig, ax = plt.subplots(1, 2, figsize=(10, 3))
        days = [r["date"].isoformat() for r in per_day]  # categorical axis: one tick per date
        ax[0].plot(days, [r["novel_share"] for r in per_day], "o-", color="tab:red")
        ax[0].set_title("share of novel states per drive-log date", fontsize=9)
        ax[1].plot(days, [r["clusters"] for r in per_day], "o-", color="tab:blue")
        ax[1].set_title("clusters present per date", fontsize=9)
        for a in ax:
            a.tick_params(labelsize=7)
            a.tick_params(axis="x", rotation=30)
        fig.tight_layout()
        sections.append(f'<h2>Novelty and clusters over time</h2><img src="{_png(fig)}">')

    # selection
    sel = lake.read("selections")
    if sel.num_rows:
        sel_run = run_id if run_id in set(sel.column("run_id").to_pylist()) else pc.max(sel.column("run_id")).as_py()
        mine = sel.filter(pc.equal(sel.column("run_id"), sel_run))
        reasons, counts = np.unique(np.asarray(mine.column("reason").to_pylist()), return_counts=True)
        fig, ax = plt.subplots(figsize=(5, 2.6))
        ax.barh(reasons, counts, color=["tab:orange", "tab:red", "tab:green", "tab:gray"][: len(reasons)])
        for y, c in enumerate(counts):
            ax.text(c, y, f" {c}", va="center", fontsize=8)
        ax.set_title(f"selection {sel_run}: {mine.num_rows} states by reason", fontsize=9)
        sections.append(f'<h2>Selection</h2><img src="{_png(fig)}">')

    # retraining metrics
    metrics_path = join(lake.tables_dir, "metrics")
    if lake.isdir(metrics_path):
        try:
            t = lake.delta("metrics")
            if t is None:
                raise LakeError(f"{metrics_path} is not a Delta table")
            m = t.to_pyarrow_dataset().to_table().to_pylist()
            m = sorted(m, key=lambda r: str(r.get("created_at")))[-30:]
            rows = "".join("<tr>" + "".join(f"<td>{html.escape(str(r.get(k)))}</td>" for k in
                                            ("model", "pool_size", "metric", "value", "created_at")) + "</tr>" for r in m)
            sections.append("<h2>Latest retraining metrics</h2><table><tr><th>model</th><th>pool</th><th>metric</th>"
                            f"<th>value</th><th>when</th></tr>{rows}</table>")
        except Exception as exc:  # noqa: BLE001 - a report must render even without metrics
            log.warning("metrics table unreadable: %s", exc)

    # runs
    rows = []
    for r in run_rows[-20:]:
        counts = json.loads(r["counts"] or "{}")
        brief = {k: v for k, v in counts.items() if isinstance(v, (int, float, str))}
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in (
            r["run_id"], r["command"], r["status"], r["finished_at"], json.dumps(brief)[:160])) + "</tr>")
    sections.append("<h2>Runs</h2><table><tr><th>run</th><th>command</th><th>status</th><th>finished</th>"
                    f"<th>counts</th></tr>{''.join(rows)}</table>")

    n_cl = len(np.unique(clustered.column("cluster_id").to_numpy())) if clustered.num_rows else 0
    head = (f"<p>lake <code>{html.escape(str(lake.root))}</code> — run <b>{html.escape(str(run_id))}</b> — "
            f"{st.num_rows:,} trajectory-states, {n_cl:,} clusters — generated "
            f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC</p>")
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>curation report {html.escape(str(run_id))}</title>
<style>body{{font-family:system-ui,sans-serif;margin:24px;max-width:1100px;color:#222}}
h1{{font-size:22px}}h2{{font-size:16px;margin-top:28px;border-bottom:1px solid #ddd}}
img{{max-width:100%}}table{{border-collapse:collapse;font-size:12px}}td,th{{border:1px solid #ddd;padding:3px 6px}}
code{{background:#f4f4f4}}</style></head><body><h1>curation report</h1>{head}{''.join(sections)}</body></html>"""
    path = location(out) if out is not None else lake.path("reports", str(run_id), "report.html")
    lake.makedirs(parent_of(path))
    lake.write_text(path, page)
    return path
