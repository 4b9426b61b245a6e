"""Configuration of the state-building stage (SPEC §2, §8)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from curation.errors import ConfigError

#: Keyframes lie on this grid of ``timestamp_us`` (2 Hz, SPEC §2); fixed by the contract.
GRID_STEP_US = 500_000
FUTURE_STEPS = 12  # +0.5 … +6.0 s
PAST_STEPS = 4  # -2.0 … -0.5 s


@dataclass(frozen=True)
class StatesConfig:
    """How raw poses become trajectory-states.

    max_gap_s: longest stretch between two consecutive samples that may be interpolated across;
        a keyframe whose 8-s window contains a longer gap is dropped (never invented).
    jump_m: a position jump (teleport) is a displacement this much larger than the motion of the
        surrounding samples explains; no keyframe window may span one.
    max_speed_mps: plausible top speed, used where no local motion estimate exists.
    ts_min_us / ts_max_us: plausible timestamp range (catches seconds, ms or ns mistaken for µs).
    xy_max_m / yaw_max_rad: plausible pose: a row beyond them is quarantined (``pose_out_of_range``).
    speed_max_mps / accel_max_mps2 / yaw_rate_max_rps: plausible optional values (``speed``,
        ``accel``, ``yaw_rate``): a value beyond them (a float32-max sentinel, a unit mistake) is
        nulled and counted (``optional_values_nulled``), as NaN is. The same bounds hold for the
        built states (``v``, ``a``, ``h``, and the future and past paths within ``speed_max_mps``
        times their horizon): a state beyond them is quarantined (``implausible_state``), so no
        finite but absurd value reaches the clustering.
    """

    max_gap_s: float = 0.5
    jump_m: float = 2.0
    max_speed_mps: float = 70.0
    ts_min_us: int = 946_684_800_000_000  # 2000-01-01T00:00:00Z
    ts_max_us: int = 4_102_444_800_000_000  # 2100-01-01T00:00:00Z
    xy_max_m: float = 1e8
    yaw_max_rad: float = 1e3
    speed_max_mps: float = 100.0
    accel_max_mps2: float = 50.0
    yaw_rate_max_rps: float = 10.0

    def __post_init__(self) -> None:
        _positive("max_gap_s", self.max_gap_s)
        _positive("jump_m", self.jump_m)
        _positive("max_speed_mps", self.max_speed_mps)
        for name in ("xy_max_m", "yaw_max_rad", "speed_max_mps", "accel_max_mps2", "yaw_rate_max_rps"):
            _positive(name, getattr(self, name))
        if self.ts_min_us >= self.ts_max_us:
            raise ConfigError(f"ts_min_us={self.ts_min_us} must be below ts_max_us={self.ts_max_us}")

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
            "xy_max_m": float(self.xy_max_m),
            "yaw_max_rad": float(self.yaw_max_rad),
            "speed_max_mps": float(self.speed_max_mps),
            "accel_max_mps2": float(self.accel_max_mps2),
            "yaw_rate_max_rps": float(self.yaw_rate_max_rps),
        }

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _positive(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"StatesConfig.{name} must be a positive number, got {value!r}")
