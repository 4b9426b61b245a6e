"""The nightly job's configuration: one TOML file (an example is ``jobs/nightly.toml``)."""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

from curation.cluster.config import StreamConfig
from curation.errors import ConfigError
from curation.select.algorithm import SelectConfig
from curation.settings import from_mapping, setting, validate
from curation.states.config import StatesConfig


#: The states section is the stage's own configuration, the select section the selection's.
StatesSection = StatesConfig
SelectSection = SelectConfig


@dataclass(frozen=True)
class ClusterSection(StreamConfig):
    """The clustering settings of the nightly job and of ``curation cluster``: the summary's
    (:class:`curation.cluster.config.StreamConfig`, declared once there) and the distance weights."""

    SECTION: ClassVar[str] = "cluster"

    k_a: float = setting(1.0 / 20.0, "distance weight of |Δ acceleration|", ge=0)
    k_v: float = setting(1.0 / 40.0, "distance weight of |Δ speed|", ge=0)
    k_h: float = setting(1.0, "distance weight of |Δ heading-change rate|", ge=0)


@dataclass(frozen=True)
class RunSection:
    """How the nightly job runs (validated on construction)."""

    SECTION: ClassVar[str] = "run"

    backend: str = setting("local", "local (threads) or ray (states and clustering as Ray tasks; RAY_ADDRESS "
                                    "selects the cluster)", choices=("local", "ray"))
    stale_lock_hours: float = setting(12.0, "a lock older than this, or whose process is gone, is taken over", gt=0)
    keep_hours: int = setting(168, "files that the night's rewrites of the summary, novelty and clusters replaced are "
                                   "deleted once older than this (Delta vacuum; time travel reaches back this far); "
                                   "0 deletes them at once", ge=0)
    compact_files: int = setting(16, "the run log (`runs`, a file per run) is compacted into one file (Delta "
                                     "OPTIMIZE, beside the selection) once it holds this many files; the files it "
                                     "replaced go with the vacuum after keep_hours; 0: never", ge=0)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class NightlyConfig:
    states: StatesConfig = field(default_factory=StatesConfig)
    cluster: ClusterSection = field(default_factory=ClusterSection)
    select: SelectConfig = field(default_factory=SelectConfig)
    run: RunSection = field(default_factory=RunSection)
    # storage options of an object-store lake (deltalake spelling: AWS_ENDPOINT_URL = "...", ...);
    # credentials are better left to the environment
    storage: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != "storage" and not isinstance(getattr(self, f.name), SECTIONS[f.name]):
                raise ConfigError(f"NightlyConfig.{f.name} must be a {SECTIONS[f.name].__name__}, "
                                  f"got {getattr(self, f.name)!r}")

    def to_dict(self) -> dict[str, Any]:
        """The configuration as recorded in ``runs.params`` (storage option names only, no values)."""
        out = asdict(self)
        out["storage"] = sorted(self.storage)
        return out


#: The sections of the TOML file, each a settings class (curation.settings).
SECTIONS: dict[str, type[Any]] = {"states": StatesConfig, "cluster": ClusterSection, "select": SelectConfig,
                                  "run": RunSection}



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
        if section not in SECTIONS:
            raise ConfigError(f"{p}: unknown section [{section}] (known: {', '.join(SECTIONS)}, storage)")
        if not isinstance(values, dict):
            raise ConfigError(f"{p}: [{section}] must be a table")
        parts[section] = from_mapping(SECTIONS[section], values, str(p))
    return NightlyConfig(**parts)

