"""How much the report draws: every cap on what goes into the page, so a large lake stays small."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class ReportConfig:
    """Caps on what the page holds (the page says what it sampled).

    - ``map_states``: states drawn on the map (uniform random sample; the selected states of the
      run are drawn on top, up to ``map_selected``);
    - ``path_points``: drive-log path vertices under the map (every k-th keyframe of each log);
    - ``browser_per_order``: clusters taken for each order of the cluster browser (size, novelty,
      labeled share, selected), the union is browsed; ``browser_singletons``: novel singletons;
    - ``members_per_cluster``: member futures drawn per browsed cluster (selected and labeled
      members first, up to a quarter each);
    - ``selected_per_cluster``: selected states listed per cluster;
    - ``runs_shown``: newest runs in the health table; ``quarantine_examples``: rows per reason.
    """

    map_states: int = 25_000
    map_selected: int = 5_000
    path_points: int = 40_000
    browser_per_order: int = 60
    browser_singletons: int = 60
    members_per_cluster: int = 24
    selected_per_cluster: int = 8
    runs_shown: int = 40
    quarantine_examples: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if name == "seed":
                continue
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"ReportConfig.{name} must be a positive integer, got {value!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
