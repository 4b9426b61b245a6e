"""The nightly job's configuration: one TOML file (an example is ``jobs/nightly.toml``)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from curation.cluster.config import StreamConfig
from curation.errors import ConfigError


@dataclass(frozen=True)
class StatesSection:
    max_gap_s: float = 0.5


@dataclass(frozen=True)
class ClusterSection:
    tau: float = 10.0
    k_a: float = 1.0 / 20.0
    k_v: float = 1.0 / 40.0
    k_h: float = 1.0
    # the clustering summary (curation.cluster.config.StreamConfig, which validates them): exact up
    # to exact_max_states distinct states or exact_max_pairs tau-pairs, then micro-clusters of
    # d-radius resolution * tau; max_pairs bounds one run's average linkage
    exact_max_states: int = 50_000
    exact_max_pairs: float = 20e6
    resolution: float = 0.1
    absorb_cap: float = 2.0
    max_pairs: float = 80e6

    def stream_config(self) -> StreamConfig:
        return StreamConfig(tau=self.tau, exact_max_states=self.exact_max_states, exact_max_pairs=self.exact_max_pairs,
                            resolution=self.resolution, absorb_cap=self.absorb_cap, max_pairs=self.max_pairs)


@dataclass(frozen=True)
class SelectSection:
    budget: int = 1000
    alpha: float = 0.5
    beta: float = 0.4
    seed: int = 0


@dataclass(frozen=True)
class RunSection:
    backend: str = "local"  # 'local' (threads) or 'ray' (states and clustering as Ray tasks; RAY_ADDRESS selects the cluster)
    stale_lock_hours: float = 12.0


@dataclass(frozen=True)
class NightlyConfig:
    states: StatesSection = field(default_factory=StatesSection)
    cluster: ClusterSection = field(default_factory=ClusterSection)
    select: SelectSection = field(default_factory=SelectSection)
    run: RunSection = field(default_factory=RunSection)
    # storage options of an object-store lake (deltalake spelling: AWS_ENDPOINT_URL = "...", ...);
    # credentials are better left to the environment
    storage: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        c, s = self.cluster, self.select
        for name, v in (("cluster.tau", c.tau), ("states.max_gap_s", self.states.max_gap_s),
                        ("run.stale_lock_hours", self.run.stale_lock_hours)):
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"{name} must be a positive number, got {v!r}")
        for name, v in (("cluster.k_a", c.k_a), ("cluster.k_v", c.k_v), ("cluster.k_h", c.k_h)):
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"{name} must be a number >= 0, got {v!r}")
        try:
            c.stream_config()
        except ConfigError as e:
            raise ConfigError(f"[cluster]: {e}") from None
        if not isinstance(s.budget, int) or s.budget < 0:
            raise ConfigError(f"select.budget must be an integer >= 0, got {s.budget!r}")
        if not isinstance(s.alpha, (int, float)) or not 0 <= s.alpha <= 1:
            raise ConfigError(f"select.alpha must be in [0, 1], got {s.alpha!r}")
        if not isinstance(s.beta, (int, float)) or not 0 < s.beta <= 1:
            raise ConfigError(f"select.beta must be in (0, 1], got {s.beta!r}")
        if not isinstance(s.seed, int):
            raise ConfigError(f"select.seed must be an integer, got {s.seed!r}")
        if self.run.backend not in ("local", "ray"):
            raise ConfigError(f"run.backend must be 'local' or 'ray', got {self.run.backend!r}")

    def to_dict(self) -> dict[str, Any]:
        """The configuration as recorded in ``runs.params`` (storage option names only, no values)."""
        out = asdict(self)
        out["storage"] = sorted(self.storage)
        return out


_SECTIONS = {"states": StatesSection, "cluster": ClusterSection, "select": SelectSection, "run": RunSection}


def load_config(path: str | Path | None) -> NightlyConfig:
    """Read a TOML config; unknown sections or keys are errors (a typo must not pass silently)."""
    if path is None:
        return NightlyConfig()
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {p}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    parts: dict[str, Any] = {}
    for section, values in raw.items():
        if section == "storage":
            if not isinstance(values, dict) or any(isinstance(v, dict | list) for v in values.values()):
                raise ConfigError(f"{p}: [storage] must be a table of KEY = \"value\" storage options")
            parts["storage"] = {k.upper(): (str(v).lower() if isinstance(v, bool) else str(v)) for k, v in values.items()}
            continue
        if section not in _SECTIONS:
            raise ConfigError(f"{p}: unknown section [{section}] (known: {', '.join(_SECTIONS)}, storage)")
        if not isinstance(values, dict):
            raise ConfigError(f"{p}: [{section}] must be a table")
        known = {f.name for f in fields(_SECTIONS[section])}
        for key in values:
            if key not in known:
                raise ConfigError(f"{p}: unknown key {section}.{key} (known: {', '.join(sorted(known))})")
        parts[section] = _SECTIONS[section](**values)
    return NightlyConfig(**parts)
