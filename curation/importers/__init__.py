"""Importers: public driving data sets and simulators → drive logs in a lake (SPEC §1).

>>> from curation.importers import import_nuscenes, import_sumo          # doctest: +SKIP
>>> import_nuscenes("/data/sets/nuscenes", "v1.0-mini", lake="lake")      # doctest: +SKIP
>>> import_sumo("fcd.xml", "lake", start="2024-05-01T08:00:00Z")          # doctest: +SKIP

``import_nuscenes_agents`` (tracked agents), ``import_argoverse2`` and ``import_tracks`` (any
CSV / Parquet tracks file) stream through one writer (``_stream``). All return an :class:`ImportSummary` and raise :class:`ImporterError` (a
:class:`curation.errors.InputError`) when the input cannot be imported at all. See
``docs/importers/README.md``.
"""

from ._common import ImporterError, ImportSummary, wrap_angle, yaw_from_quaternion
from ._stream import read_splits
from .argoverse import import_argoverse2
from .nuscenes import PredictionSplit, import_nuscenes, import_nuscenes_agents, read_prediction_split
from .sumo import import_sumo, sumo_yaw
from .tracks import PRESETS, TrackMapping, import_tracks, parse_map

__all__ = [
    "ImportSummary",
    "ImporterError",
    "import_nuscenes",
    "import_nuscenes_agents",
    "import_argoverse2",
    "import_tracks",
    "TrackMapping",
    "PRESETS",
    "parse_map",
    "read_splits",
    "read_prediction_split",
    "PredictionSplit",
    "import_sumo",
    "sumo_yaw",
    "wrap_angle",
    "yaw_from_quaternion",
]
