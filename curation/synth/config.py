"""Configuration of the fleet simulator.

All physical fields carry their unit in the name (``_m``, ``_s``, ``_hz``,
``_mps``, ``_mps2``, ``_ms``, ``_per_hour``, ``_per_km``). Probabilities of the
rare manoeuvres are per drive (log). Every field is validated in
``__post_init__``; an invalid value raises ``ValueError`` naming the field and
the value.
"""

from __future__ import annotations

import datetime
import math
from dataclasses import dataclass, fields

__all__ = ["SynthConfig"]


@dataclass(frozen=True)
class SynthConfig:
    """Parameters of a synthetic fleet lake.

    Sizing: ``vehicles`` x ``days`` vehicle-days, each with about
    ``drives_per_day_mean`` drives of about ``drive_minutes_mean`` minutes.
    If ``rows_target`` is set, the driving time of every vehicle-day is sized
    so the whole lake has about that many rows (drives are cut at their
    planned duration, like a logger that splits recordings into chunks).
    """

    # --- size ---------------------------------------------------------------
    vehicles: int = 8
    days: int = 1
    start: datetime.date = datetime.date(2024, 1, 1)
    seed: int = 0
    rows_target: int | None = None
    drives_per_day_mean: float = 4.0
    drive_minutes_mean: float = 20.0
    drive_minutes_min: float = 2.0
    drive_minutes_max: float = 90.0

    # --- logging model ------------------------------------------------------
    log_rate_hz_min: float = 10.0
    log_rate_hz_max: float = 20.0
    timestamp_jitter_ms: float = 2.0
    gps_noise_m: float = 0.03
    gps_noise_corr_s: float = 5.0
    yaw_noise_rad: float = 0.002
    dropout_rate_per_hour: float = 2.0
    dropout_s_min: float = 0.3
    dropout_s_max: float = 5.0
    can_share: float = 0.5
    speed_noise_mps: float = 0.02
    accel_noise_mps2: float = 0.03
    yaw_rate_noise_radps: float = 0.001

    # --- road network -------------------------------------------------------
    grid_blocks: int = 10
    block_m: float = 160.0
    ring_margin_m: float = 600.0

    # --- driver / vehicle dynamics -----------------------------------------
    lateral_accel_max_mps2: float = 3.0
    accel_max_mps2: float = 2.5
    decel_comfort_mps2: float = 3.0
    hard_brake_decel_mps2_min: float = 6.0
    hard_brake_decel_mps2_max: float = 8.5
    lane_changes_per_km: float = 0.8

    # --- scenario frequencies (per drive) ------------------------------------
    p_highway: float = 0.35
    p_congestion: float = 0.3
    p_u_turn: float = 0.04
    p_hard_brake: float = 0.05
    p_reverse_parking: float = 0.3
    p_idle_start: float = 0.3
    p_idle_end: float = 0.2
    p_curb_stop: float = 0.1

    def __post_init__(self) -> None:
        self._check_types()
        self._check_ranges()

    def _bad(self, name: str, why: str) -> None:
        raise ValueError(f"SynthConfig.{name}={getattr(self, name)!r}: {why}")

    def _check_types(self) -> None:
        bad = self._bad
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "start":
                if not isinstance(v, datetime.date) or isinstance(v, datetime.datetime):
                    bad(f.name, "must be a datetime.date")
                continue
            if f.name == "rows_target" and v is None:
                continue
            if f.type in ("int", "int | None"):
                if isinstance(v, bool) or not isinstance(v, int):
                    bad(f.name, "must be an int")
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    bad(f.name, "must be a finite number")

    def _check_ranges(self) -> None:
        bad = self._bad
        for name in ("vehicles", "days", "grid_blocks"):
            if getattr(self, name) < 1:
                bad(name, "must be >= 1")
        if self.vehicles > 100_000:
            bad("vehicles", "must be <= 100000")
        if self.seed < 0:
            bad("seed", "must be >= 0")
        if self.rows_target is not None and self.rows_target < 1:
            bad("rows_target", "must be None or >= 1")
        if self.grid_blocks % 5 != 0:
            bad("grid_blocks", "must be a multiple of 5 (arterials every 5 blocks)")
        if not 60.0 <= self.block_m <= 1000.0:
            bad("block_m", "must be in [60, 1000]")
        if not 400.0 <= self.ring_margin_m <= 5000.0:
            bad("ring_margin_m", "must be in [400, 5000]")
        if not 0 < self.drives_per_day_mean <= 50:
            bad("drives_per_day_mean", "must be in (0, 50]")
        if not 0 < self.drive_minutes_min <= self.drive_minutes_mean:
            bad("drive_minutes_min", "must be > 0 and <= drive_minutes_mean")
        if not self.drive_minutes_mean <= self.drive_minutes_max <= 600:
            bad("drive_minutes_max", "must be >= drive_minutes_mean and <= 600")
        if not 1.0 <= self.log_rate_hz_min <= self.log_rate_hz_max:
            bad("log_rate_hz_min", "must be >= 1 and <= log_rate_hz_max")
        if self.log_rate_hz_max > 100.0:
            bad("log_rate_hz_max", "must be <= 100")
        if not 0 <= self.timestamp_jitter_ms <= 1000.0 / self.log_rate_hz_max / 8:
            bad("timestamp_jitter_ms", "must be in [0, period/8] so timestamps stay increasing")
        for name in ("gps_noise_m", "yaw_noise_rad", "speed_noise_mps", "accel_noise_mps2",
                     "yaw_rate_noise_radps", "dropout_rate_per_hour", "lane_changes_per_km"):
            if getattr(self, name) < 0:
                bad(name, "must be >= 0")
        self._check_noise_and_dynamics()

    def _check_noise_and_dynamics(self) -> None:
        bad = self._bad
        if self.gps_noise_m > 5.0:
            bad("gps_noise_m", "must be <= 5")
        if self.gps_noise_corr_s <= 0:
            bad("gps_noise_corr_s", "must be > 0")
        if not 0 < self.dropout_s_min <= self.dropout_s_max <= 600:
            bad("dropout_s_min", "need 0 < dropout_s_min <= dropout_s_max <= 600")
        for name in ("lateral_accel_max_mps2", "accel_max_mps2", "decel_comfort_mps2"):
            if not 0.5 <= getattr(self, name) <= 5.0:
                bad(name, "must be in [0.5, 5]")
        if not self.decel_comfort_mps2 < self.hard_brake_decel_mps2_min <= self.hard_brake_decel_mps2_max <= 12:
            bad("hard_brake_decel_mps2_min",
                "need decel_comfort_mps2 < hard_brake_decel_mps2_min <= hard_brake_decel_mps2_max <= 12")
        for f in fields(self):
            if f.name.startswith("p_") or f.name == "can_share":
                v = getattr(self, f.name)
                if not 0.0 <= v <= 1.0:
                    bad(f.name, "must be a probability in [0, 1]")
