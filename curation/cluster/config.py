"""The clustering stage's settings: one frozen, validated dataclass (``curation cluster``, the
nightly job's ``[cluster]`` table and :func:`curation.cluster.stage.run_cluster` all read it)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from curation.errors import ConfigError

#: SPEC §4 default cut
DEFAULT_TAU = 10.0


@dataclass(frozen=True)
class StreamConfig:
    """How the lake's clustering summary is kept and clustered (docs/decisions/0018).

    The summary is exact (one micro-cluster per distinct state vector; average linkage over it is
    exact UPGMA) while the lake holds at most ``exact_max_states`` distinct states or its τ-pairs
    fit ``exact_max_pairs``; beyond that it keeps micro-clusters of d-radius ``resolution · τ``.
    """

    tau: float = DEFAULT_TAU
    #: the summary stays exact up to this many distinct states ...
    exact_max_states: int = 50_000
    #: ... or beyond it while the estimated τ-pairs between them are at most this (≈ 45 B each)
    exact_max_pairs: float = 20e6
    #: micro-cluster radius of the approximate summary, as a share of τ
    resolution: float = 0.1
    #: a micro-cluster stops absorbing once its members may lie farther than cap · radius
    absorb_cap: float = 2.0
    #: pair budget of one run's average linkage; above it the run groups micro-clusters once more
    #: for itself (a coarser resolution, reported in the run)
    max_pairs: float = 30e6

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"cluster setting {f.name} must be a finite number, got {v!r}")
        if self.tau <= 0:
            raise ConfigError(f"tau must be positive, got {self.tau!r}")
        if self.exact_max_states < 0 or self.exact_max_pairs < 0 or self.max_pairs < 0:
            raise ConfigError("exact_max_states, exact_max_pairs and max_pairs must be >= 0")
        if not 0 < self.resolution <= 0.5:
            raise ConfigError(f"resolution must be in (0, 0.5] (a share of tau), got {self.resolution!r}")
        if self.absorb_cap < 1:
            raise ConfigError(f"absorb_cap must be >= 1, got {self.absorb_cap!r}")

    @property
    def radius(self) -> float:
        """The approximate summary's micro-cluster radius (d, metres)."""
        return self.resolution * self.tau

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
