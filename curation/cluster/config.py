"""The clustering stage's settings: one frozen, validated dataclass. ``curation cluster``'s options,
the nightly job's ``[cluster]`` table (:class:`curation.nightly.config.ClusterSection`, which adds
the distance weights) and :func:`curation.cluster.stage.run_cluster` all come from it."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, ClassVar

from curation.settings import setting, validate

#: SPEC §4 default cut
DEFAULT_TAU = 10.0


@dataclass(frozen=True)
class StreamConfig:
    """How the lake's clustering summary is kept and clustered (docs/decisions/0018).

    The summary is exact (one micro-cluster per distinct state vector; average linkage over it is
    exact UPGMA) while the lake holds at most ``exact_max_states`` distinct states or their τ-pairs
    fit ``exact_max_pairs``; beyond that it keeps micro-clusters of d-radius ``resolution · τ``.
    """

    SECTION: ClassVar[str] = "cluster"

    tau: float = setting(DEFAULT_TAU, "cophenetic cut of the UPGMA dendrogram: states closer than τ share a cluster",
                         gt=0)
    exact_max_states: int = setting(50_000, "the clustering summary stays exact up to this many distinct states",
                                    ge=0)
    exact_max_pairs: float = setting(20e6, "... or beyond them while the estimated τ-pairs between them are at most "
                                           "this many (about 45 bytes each)", ge=0)
    resolution: float = setting(0.1, "micro-cluster d-radius of the approximate summary, as a share of τ",
                                gt=0, le=0.5)
    absorb_cap: float = setting(2.0, "a micro-cluster stops absorbing once its members may lie farther than "
                                     "absorb_cap · radius", ge=1)
    max_pairs: float = setting(30e6, "pair budget of one run's average linkage; above it the run groups "
                                     "micro-clusters once more (a coarser resolution, reported in the run)", ge=0)
    linkage: str = setting("incremental", "approximate summary, night by night: 'incremental' links the night's new "
                                          "micro-clusters with the existing clusters (one blob each; clusters may merge, "
                                          "split only when re-opened; cost follows the night), 'full' re-links every "
                                          "micro-cluster "
                                          "(cost follows the summary)", choices=("incremental", "full"))
    blob_min_states: int = setting(10, "incremental linkage: clusters of at least this many states enter as one blob; "
                                       "the micro-clusters of smaller ones are re-linked one by one", ge=1)
    reopen_share: float = setting(0.25, "incremental linkage: a cluster that the states absorbed tonight grew by at "
                                        "least this share is re-opened — its micro-clusters re-linked one by one, so "
                                        "it may split; the most grown first, while the linkage's pairs stay within "
                                        "twice those of the night's own points (0: never)", ge=0)
    compact_share: float = setting(0.5, "a run appends the summary rows it changed, then rewrites (compacts) the segment "
                                        "whose superseded rows are most, once they reach half this share of its rows, "
                                        "and more segments while the superseded rows exceed this share of all rows "
                                        "(0: every run compacts every segment it changed)", ge=0)
    compact_segment: int = setting(262_144, "micro-clusters per segment of the stored summary (its Delta partition): "
                                            "the unit a compaction rewrites", ge=1)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def radius(self) -> float:
        """The approximate summary's micro-cluster radius (d, metres)."""
        return self.resolution * self.tau

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if k in _FIELDS}

    def stream_config(self) -> StreamConfig:
        """The summary's settings alone (a subclass may add others, such as the distance weights)."""
        return StreamConfig(**self.to_dict())


_FIELDS = ("tau", "exact_max_states", "exact_max_pairs", "resolution", "absorb_cap", "max_pairs", "linkage",
           "blob_min_states", "reopen_share", "compact_share", "compact_segment")
#: settings a run may change without rebuilding the summary (they only decide how tonight links or stores it)
RUN_ONLY = ("max_pairs", "linkage", "blob_min_states", "reopen_share", "compact_share", "compact_segment")
