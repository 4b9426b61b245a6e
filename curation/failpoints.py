"""Named crash points for crash-safety tests (like failpoints in databases).

``failpoint(name)`` kills the process with SIGKILL — no cleanup, no ``finally`` — when the
environment variable ``CURATION_FAILPOINT`` equals ``name``. Unset (always, outside tests), it
does nothing. The names are listed in ``POINTS``.
"""

from __future__ import annotations

import os
import signal

POINTS = (
    "states.committed",  # trajectory_states committed; quarantine and the run record not yet
    "cluster.summary_committed",  # micro_clusters and clusters committed; assignments and the run record not yet
    "nightly.before_select",  # states and clusters done; the night's selection not yet made
    "select.committed",  # manifest and selections written; the run record not yet
)


def failpoint(name: str) -> None:
    if os.environ.get("CURATION_FAILPOINT") == name:
        os.kill(os.getpid(), signal.SIGKILL)
