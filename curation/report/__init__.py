"""``curation report``: one self-contained, interactive HTML page per run — the night at a glance.

- where: the night's states on the map, coloured by novelty, selected states marked, drive-log
  paths underneath, one date or all;
- what: a sortable cluster browser (size, novelty, labeled share, selected) with each cluster's
  member futures in the vehicle frame, its size night by night, its labeled and selected members;
  the novel singletons in the same form;
- why and how much: the selection by reason with α, β and budget against the candidates it had,
  labeled coverage by cluster size, novelty over nights (on a cold-start lake: the clusters each
  night brought, since everything is novel), the retraining metrics over runs;
- health: every run's counts and per-step timings, quarantine by reason with examples, warnings
  (approximate clustering and its agreement estimate, failed runs, random fill).

:mod:`~curation.report.collect` computes the numbers (tag columns through
:func:`curation.tagged.tagged_states` only), :mod:`~curation.report.figures` the Plotly figures,
:mod:`~curation.report.render` the page (jinja2 template, plotly.js inlined: no CDN, works
offline). :class:`~curation.report.config.ReportConfig` caps what is drawn, so a 1M-state lake's
page stays a few MB; the page lists what it sampled.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from curation.errors import LakeError
from curation.lake import Lake, Location, location, parent_of
from curation.report.config import ReportConfig
from curation.report.data import Runs

log = logging.getLogger(__name__)

__all__ = ["ReportConfig", "build_report"]


def build_report(lake: Lake | str, run_id: str | None = None, out: Path | str | None = None,
                 seed: int = 0, config: ReportConfig | None = None) -> Location:
    """Write ``<lake>/reports/<run_id>/report.html`` (or ``out``) and return its path.

    ``run_id``: the run the page is about (default: the newest); its selection is the one shown
    (or the newest made before it). ``config`` caps what is drawn (``seed`` is its sampling seed
    when no config is given)."""
    from curation.report.collect import collect
    from curation.report.render import render

    t0 = time.perf_counter()
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    cfg = config or ReportConfig(seed=seed)
    if not lake.has_table("trajectory_states"):
        raise LakeError(f"no trajectory_states in {lake.root}: nothing to report", lake=str(lake.root))
    runs = Runs.read(lake)
    if run_id is None:
        run_id = runs.rows[-1]["run_id"] if runs.rows else "latest"
    elif run_id not in runs.ids():
        raise LakeError(f"no run {run_id!r} in {lake.root}/tables/runs", lake=str(lake.root), table="runs")
    rd = collect(lake, run_id, runs, cfg)
    rd.timings["collect_s"] = time.perf_counter() - t0
    rd.timings["total_s"] = rd.timings["collect_s"]
    page = render(rd)
    rd.timings["total_s"] = time.perf_counter() - t0
    path = location(out) if out is not None else lake.path("reports", str(run_id), "report.html")
    lake.makedirs(parent_of(path))
    lake.write_text(path, page)
    log.info("report %s: %.1f MB in %.1f s (%s)", path, len(page.encode()) / 1e6, time.perf_counter() - t0,
             ", ".join(f"{k} {v:.1f}" for k, v in rd.timings.items()))
    return path
