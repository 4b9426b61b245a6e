"""Budgeted selection of the next annotation batch (SPEC §6) and its manifest (SPEC §7)."""

from __future__ import annotations

from curation.select.algorithm import (
    FAMILIAR,
    NOVEL_CLUSTER,
    NOVEL_SINGLETON,
    RANDOM_FILL,
    REASONS,
    NotClusteredError,
    SelectConfig,
    Selection,
    canonical_order,
    depth_cap,
    select,
)
from curation.select.stage import SelectSummary, labeled_mask, run_select, segments_table

__all__ = [
    "FAMILIAR", "NOVEL_CLUSTER", "NOVEL_SINGLETON", "RANDOM_FILL", "REASONS", "NotClusteredError",
    "SelectConfig", "SelectSummary", "Selection", "canonical_order", "depth_cap", "labeled_mask",
    "run_select", "segments_table", "select",
]
