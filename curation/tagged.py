"""Every trajectory-state with its tags: the one way stages and reports read tags.

Tags (SPEC §5, §7: ``cluster_id``, ``cluster_size``, ``is_singleton``, ``is_novel``, ``novelty``,
``typicality`` …) are a property of the lake's clustering, not of a state's row. Readers go
through :func:`tagged_states` (Python) or the ``tagged_states`` view (``curation sql``), so where
the tags are stored is the clustering stage's business alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pyarrow as pa

from curation.lake import Lake


def tagged_states(lake: Lake | str, columns: Sequence[str] | None = None, filters: Any = None) -> pa.Table:
    """The trajectory-states with their tag columns (all columns, or ``columns``).

    ``filters`` is a pyarrow expression over the state columns (e.g. a date filter)."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    return lake.read("trajectory_states", columns=columns, filters=filters)
