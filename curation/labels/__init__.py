"""``curation labels``: record which trajectory-states are annotated (the ``labels`` table, SPEC §5).

- :func:`add_labels`: a manifest written by ``curation select`` came back from annotation, whole or in
  part (vendors return partial batches);
- :func:`import_labels`: labels produced elsewhere, as a file of ``state_id`` values or of log time
  windows (``log_id``, ``start_us``, ``end_us``).

Each call is one commit to ``labels`` (none when nothing is new) and one row in ``runs``. A state
is never labeled twice; states already labeled are counted and skipped.
"""

from __future__ import annotations

from curation.labels.stage import LabelsError, LabelsSummary, add_labels, import_labels, read_id_file

__all__ = ["LabelsError", "LabelsSummary", "add_labels", "import_labels", "read_id_file"]
