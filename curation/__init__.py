"""curation: nightly data-lake curation for autonomous-driving fleets.

Builds trajectory-states from ego-vehicle drive logs, clusters them, tags novelty relative to what is
already labeled, and selects what to annotate under a budget ("perception without vision").
"""

from importlib import metadata as _metadata

try:
    #: the installed distribution's version; pyproject.toml is its one source
    __version__ = _metadata.version("curation")
except _metadata.PackageNotFoundError:  # a source tree on sys.path that was never installed
    __version__ = "0+unknown"
