"""What the report reads from the lake: states with their tags, labels, selections, runs, metrics.

:func:`states_with_tags` is the only place the report reads the tag columns (SPEC §5), and it
reads them through :func:`curation.tagged.tagged_states`, so where the clustering stage keeps them
is not the report's business.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.errors import LakeError
from curation.lake import Lake, join, location
from curation.tagged import tagged_states

log = logging.getLogger(__name__)

#: the tag columns the report uses (SPEC §5)
TAG_COLUMNS: tuple[str, ...] = ("cluster_id", "cluster_size", "is_singleton", "is_novel", "novelty", "cluster_exact")
#: the state columns the report uses besides the tags (no paths: futures are read for drawn states only)
STATE_COLUMNS: tuple[str, ...] = ("state_id", "date", "log_id", "vehicle_id", "timestamp_us", "x", "y")


def states_with_tags(lake: Lake, columns: Sequence[str] = STATE_COLUMNS,
                     tags: Sequence[str] = TAG_COLUMNS) -> pa.Table:
    """Every trajectory-state: its ``columns`` and the ``tags`` of SPEC §5 (via ``tagged_states``)."""
    return tagged_states(lake, columns=list(dict.fromkeys([*columns, *tags])))


def split_state_id(state_id: str) -> tuple[str, int]:
    """``"{log_id}@{timestamp_us}"`` → ``(log_id, timestamp_us)``; a log id may itself contain '@'
    (the timestamp is what follows the last one)."""
    log_id, sep, ts = state_id.rpartition("@")
    if not sep or not log_id:
        raise ValueError(f"not a state id (expected '<log_id>@<timestamp_us>'): {state_id!r}")
    try:
        return log_id, int(ts)
    except ValueError:
        raise ValueError(f"not a state id (timestamp after the last '@' is not an integer): {state_id!r}") from None


def futures_of(lake: Lake, state_ids: Sequence[str]) -> dict[str, np.ndarray]:
    """``state_id`` → (12, 2) future path (vehicle frame, m) for the given states only."""
    if not len(state_ids):
        return {}
    ids = pa.array(sorted(set(state_ids)), pa.string())
    t = lake.read("trajectory_states", columns=["state_id", "fut_xy"],
                  filters=pc.field("state_id").isin(ids))
    n = t.num_rows
    fut = np.asarray(t.column("fut_xy").combine_chunks().flatten().flatten(), np.float64).reshape(n, 12, 2) \
        if n else np.zeros((0, 12, 2))
    return dict(zip(t.column("state_id").to_pylist(), fut, strict=True))


def labeled_ids(lake: Lake) -> pa.Array:
    """The distinct state ids of the ``labels`` table."""
    return lake.read("labels", columns=["state_id"]).column("state_id").combine_chunks().unique()


@dataclass
class Runs:
    """The ``runs`` table as rows (oldest first), with the JSON columns decoded."""

    rows: list[dict[str, Any]]

    @classmethod
    def read(cls, lake: Lake) -> Runs:
        rows = lake.read("runs").sort_by([("started_at", "ascending"), ("run_id", "ascending")]).to_pylist()
        for r in rows:
            for k in ("params", "counts", "timings"):
                r[k] = _json(r.get(k), f"runs.{k} of run {r['run_id']}")
        return cls(rows)

    def by_command(self, command: str, status: str | None = "success") -> list[dict[str, Any]]:
        return [r for r in self.rows if r["command"] == command and (status is None or r["status"] == status)]

    def ids(self) -> set[str]:
        return {r["run_id"] for r in self.rows}


def _json(text: str | None, what: str) -> dict[str, Any]:
    if not text:
        return {}
    try:
        out = json.loads(text)
    except json.JSONDecodeError as exc:
        log.warning("%s is not JSON (%s): shown as empty", what, exc)
        return {}
    return out if isinstance(out, dict) else {"value": out}


def selection_run(lake: Lake, run_id: str | None, selections: pa.Table) -> str | None:
    """The selection the report shows: ``run_id``'s own, else the newest one made at or before it."""
    if selections.num_rows == 0:
        return None
    ids = sorted(set(selections.column("run_id").to_pylist()))
    if run_id is None or run_id in ids:
        return run_id or ids[-1]
    before = [i for i in ids if i <= run_id]  # run ids sort by time
    return before[-1] if before else None


def selection_summary(lake: Lake, runs: Runs, sel_run: str | None) -> dict[str, Any]:
    """``summary.json`` of the selection's manifest (α, β, budget, candidates at selection time);
    {} when the manifest folder is gone."""
    if sel_run is None:
        return {}
    folder = join(lake.manifests_dir, sel_run)
    for r in runs.by_command("select", status=None):
        if r["run_id"] == sel_run and r["params"].get("manifest"):
            folder = location(r["params"]["manifest"])
    summary = join(folder, "summary.json")
    try:
        return json.loads(lake.read_text(summary))
    except FileNotFoundError:
        log.warning("selection %s: no %s, candidates not shown", sel_run, summary)
        return {}
    except (OSError, json.JSONDecodeError) as exc:
        raise LakeError(f"cannot read the manifest summary {summary}: {exc}", lake=str(lake.root)) from exc
