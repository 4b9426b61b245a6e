"""The page: :class:`~curation.report.collect.ReportData` → one self-contained HTML file.

The jinja2 template ``templates/report.html.j2`` lays out the sections; the Plotly figures of
:mod:`curation.report.figures` travel as JSON next to the plotly.js bundle, inlined once, so the page
works offline (no CDN) and can be mailed or archived alone.
"""

from __future__ import annotations

import datetime as dt
import functools
import json
from typing import Any

import jinja2
import plotly.io as pio

from curation.report import figures
from curation.report.collect import REASONS, BrowserItem, ReportData, metric_stratum

#: the page's sections, in order: (id, heading, menu label); the page marks each one rendered once drawn
SECTIONS: tuple[tuple[str, str, str], ...] = (
    ("summary", "The night at a glance", "At a glance"),
    ("map", "Where: the night's states on the map", "Map"),
    ("clusters", "What: cluster browser", "Clusters"),
    ("singletons", "What: novel singletons", "Novel singletons"),
    ("selection", "Why and how much: the selection", "Selection"),
    ("coverage", "Labeled coverage by cluster size", "Coverage"),
    ("nights", "Novelty over nights", "Novelty over nights"),
    ("metrics", "Retraining metrics over runs", "Metrics"),
    ("health", "Health: runs, quarantine, warnings", "Health"),
    ("sampling", "What this page sampled", "Sampling"),
)
#: nested keys of a run's counts / timings shown in the health table (deeper ones are left out)
_MAX_DEPTH = 2
#: entries shown per cell of the health table
_MAX_ITEMS = 14


@functools.cache
def _env() -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.PackageLoader("curation.report", "templates"),
                             autoescape=jinja2.select_autoescape(["html", "j2"]), undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True)
    env.filters["num"] = _num
    env.filters["pct"] = lambda v: "–" if v is None else f"{v:.1%}"
    return env


@functools.cache
def _plotly_js() -> str:
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()


def render(rd: ReportData) -> str:
    """The whole page as a string."""
    figs: dict[str, Any] = {}

    def put(key: str, fig: Any) -> str | None:
        if fig is None:
            return None
        figs[key] = fig if isinstance(fig, dict) else json.loads(pio.to_json(fig, validate=False))
        return key

    map_fig = put("map", figures.map_figure(rd.map)) if rd.map is not None and rd.map.total else None
    browser = {}
    for it in rd.clusters + rd.singletons:
        browser[str(it.cluster_id)] = {"futures": put(f"fut-{it.cluster_id}", figures.futures_figure(it)),
                                       "sizes": put(f"size-{it.cluster_id}", figures.sizes_figure(it))}
    for ref, layout in figures.browser_layouts().items():
        figs[f"layout-{ref}"] = {"layout": layout}
    metrics = [(name, put(f"metric-{name}", fig)) for name, fig in figures.metrics_figures(rd.metrics)]
    ctx = {
        "rd": rd,
        "sections": SECTIONS,
        "heading": {sid: title for sid, title, _ in SECTIONS},
        "reasons": REASONS,
        "reason_colors": figures.REASON_COLORS,
        "map_fig": map_fig,
        "novelty_top": figures.novelty_scale(rd.map) if map_fig else None,
        "cluster_rows": [_browser_row(it) for it in rd.clusters],
        "singleton_rows": [_browser_row(it) for it in rd.singletons],
        "selection_fig": put("selection", figures.selection_figure(rd.selection)),
        "coverage_fig": put("coverage", figures.coverage_figure(rd.coverage)),
        "nights_fig": put("nights", figures.nights_figure(rd)),
        "cold_start": rd.n_labeled == 0,
        "metric_figs": metrics,
        "metric_table": latest_metrics(rd.metrics),
        "runs": run_rows(rd),
        "quarantine": [q | {"examples": rd.quarantine_examples.get((q["stage"], q["reason"]), [])}
                       for q in rd.quarantine],
        "figures_json": _script_json(figs),
        "browser_json": _script_json(browser),
        "plotly_js": _plotly_js(),
    }
    return _env().get_template("report.html.j2").render(**ctx)


def _script_json(value: Any) -> str:
    """JSON safe inside ``<script type="application/json">`` (no ``</script>`` can end it early)."""
    return json.dumps(value, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


def _browser_row(it: BrowserItem) -> dict[str, Any]:
    return {"id": it.cluster_id, "size": it.size, "labeled": it.n_labeled, "share": it.labeled_share,
            "novel": it.is_novel, "novelty": it.novelty, "first": it.first_date, "last": it.last_date,
            "selected": it.n_selected, "drawn": it.drawn_members, "picks": it.selected,
            "reasons": sorted({s["reason"] for s in it.selected})}


def latest_metrics(metrics: list[dict[str, Any]]) -> dict[str, Any]:
    """The newest retraining run's metrics, one row per (metric, stratum), a column per model."""
    if not metrics:
        return {}
    newest = max(metrics, key=lambda r: (str(r["created_at"]), r["run_id"]))["run_id"]
    rows = [r for r in metrics if r["run_id"] == newest]
    models = sorted({r["model"] for r in rows}, key=lambda m: (m == "constant_velocity", m))
    table: dict[tuple[str, str], dict[str, float]] = {}
    for r in rows:
        base, stratum = metric_stratum(r["metric"])
        table.setdefault((base, stratum or "all"), {})[r["model"]] = r["value"]
    pool = max(r["pool_size"] for r in rows)
    return {"run_id": newest, "models": models, "pool_size": pool,
            "rows": [{"metric": k[0], "stratum": k[1], "values": v} for k, v in sorted(table.items())]}


def run_rows(rd: ReportData) -> list[dict[str, Any]]:
    """The newest runs, newest first, with their counts and per-step timings flattened to short lists."""
    rows = rd.runs.rows[-rd.config.runs_shown:] if rd.runs else []
    out = []
    for r in reversed(rows):
        started, finished = r["started_at"], r["finished_at"]
        seconds = (finished - started).total_seconds() if isinstance(started, dt.datetime) else None
        timings = sorted(((k, v) for k, v in _flat(r["timings"]) if isinstance(v, (int, float))),
                         key=lambda kv: -kv[1])
        counts = [(k, v) for k, v in _flat(r["counts"]) if not k.endswith("_s")]
        out.append({"run_id": r["run_id"], "command": r["command"], "status": r["status"],
                    "started": f"{started:%Y-%m-%d %H:%M:%S}" if isinstance(started, dt.datetime) else str(started),
                    "seconds": seconds, "error": r.get("error"),
                    "counts": counts[:_MAX_ITEMS], "counts_more": max(0, len(counts) - _MAX_ITEMS),
                    "timings": timings[:_MAX_ITEMS], "timings_more": max(0, len(timings) - _MAX_ITEMS),
                    "current": r["run_id"] == rd.run_id})
    return out


def _flat(d: dict[str, Any], prefix: str = "", depth: int = 1) -> list[tuple[str, Any]]:
    """Scalar leaves of a nested dict as (dotted key, value); lists are shown by their length."""
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            if depth < _MAX_DEPTH:
                out += _flat(v, key + ".", depth + 1)
        elif isinstance(v, list):
            out.append((key, f"[{len(v)}]"))
        elif v is not None:
            out.append((key, v))
    return out


def _num(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        return f"{v:,.{digits}g}" if abs(v) < 1000 else f"{v:,.0f}"
    return str(v)
