"""A lake after two nights with labels: what the report's screenshots, benchmark and tests draw.

Night 1 simulates the fleet's first date, runs the nightly job and labels its whole selection;
night 2 does the same for the next date, so its tags and selection already see night 1's labels.
Optionally a retraining run follows each night's labels (the report's metrics section).
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from pathlib import Path

from curation.lake import Lake
from curation.nightly import NightlyConfig, run_nightly
from curation.synth import SynthConfig, synthesize

log = logging.getLogger(__name__)

#: the first night's drive-log date
START = dt.date(2024, 3, 4)


def two_nights(lake: Path | str, rows: int | None, vehicles: int, config: NightlyConfig, *, seed: int = 21,
               retrain_epochs: int = 0) -> list[str]:
    """Build the two nights in ``lake`` (``rows``: raw drive-log rows over both, None for the
    simulator's default); a lake that has both nights' labels already is left as it is.
    Returns the nightly run ids (empty when reused)."""
    from curation.labels import add_labels

    lk = Lake(lake)
    if lk.has_table("runs") and sum(r["command"] == "labels add" for r in lk.read("runs").to_pylist()) >= 2:
        return []
    runs = []
    for night in range(2):
        date = START + dt.timedelta(days=night)
        synthesize(lake, SynthConfig(vehicles=vehicles, days=1, start=date, seed=seed + night,
                                     rows_target=None if rows is None else rows // 2))
        t0 = time.perf_counter()
        s = run_nightly(lake, date=date, config=config)
        log.info("night %d (%s): %.1f s, run %s", night + 1, date, time.perf_counter() - t0, s.run_id)
        manifest = s.steps["select"]["manifest"]
        add_labels(lake, manifest)
        if retrain_epochs:
            from curation.retrain import run_retrain

            run_retrain(lake, manifest=manifest, epochs=retrain_epochs, seed=night)
        runs.append(s.run_id)
    return runs
