"""curation: nightly data-lake curation for autonomous-driving fleets.

Builds trajectory-states from ego-vehicle drive logs, clusters them, tags novelty relative to what is
already labeled, and selects what to annotate under a budget ("perception without vision").
"""

__version__ = "0.1.0"
