"""Configuration of the state-building stage (SPEC §2, §8)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, ClassVar

from curation.errors import ConfigError
from curation.settings import setting, validate

#: Keyframes lie on this grid of ``timestamp_us`` (2 Hz, SPEC §2); fixed by the contract.
GRID_STEP_US = 500_000
FUTURE_STEPS = 12  # +0.5 … +6.0 s
PAST_STEPS = 4  # -2.0 … -0.5 s


@dataclass(frozen=True)
class StatesConfig:
    """How raw poses become trajectory-states (validated on construction)."""

    SECTION: ClassVar[str] = "states"  # its name in the nightly job's TOML and in error messages

    max_gap_s: float = setting(0.5, "longest stretch between two samples that is interpolated across; a keyframe "
                                    "whose 8-s window holds a longer gap is dropped, never invented", gt=0)
    jump_m: float = setting(2.0, "a position jump (teleport) is a displacement this much larger than the motion "
                                 "of the surrounding samples explains; no keyframe window spans one", gt=0)
    max_speed_mps: float = setting(70.0, "plausible top speed, used where no local motion estimate exists", gt=0)
    ts_min_us: int = setting(946_684_800_000_000, "earliest plausible timestamp (2000-01-01; catches s, ms or ns "
                                                  "mistaken for µs)")
    ts_max_us: int = setting(4_102_444_800_000_000, "latest plausible timestamp (2100-01-01)")

    def __post_init__(self) -> None:
        validate(self)
        if self.ts_min_us >= self.ts_max_us:
            raise ConfigError(f"states.ts_min_us={self.ts_min_us} must be below states.ts_max_us={self.ts_max_us}")

    @property
    def max_gap_us(self) -> int:
        return int(round(self.max_gap_s * 1e6))

    def sql_variables(self) -> dict[str, Any]:
        """Values bound into the state-building SQL as DuckDB variables."""
        return {
            "step_us": GRID_STEP_US,
            "max_gap_us": self.max_gap_us,
            "jump_m": float(self.jump_m),
            "max_speed_mps": float(self.max_speed_mps),
            "ts_min_us": int(self.ts_min_us),
            "ts_max_us": int(self.ts_max_us),
        }

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

