"""Fleet simulator: a synthetic but realistic drive-log lake (SPEC section 1).

>>> from curation.synth import SynthConfig, synthesize
>>> summary = synthesize("lake", SynthConfig(vehicles=8, days=1))   # doctest: +SKIP
"""

from .config import SynthConfig
from .fleet import SynthSummary, make_network, synthesize, vehicle_id
from .maneuvers import MANEUVERS

__all__ = ["SynthConfig", "SynthSummary", "synthesize", "make_network", "vehicle_id", "MANEUVERS"]
