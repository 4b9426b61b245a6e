"""Fleet simulation: vehicles, their days, their drives, and the lake they write."""

from __future__ import annotations

import datetime
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .config import SynthConfig
from .drive import Driver, plan_drive
from .maneuvers import MANEUVERS
from .network import RoadNetwork, build_network
from .sensor import LogArrays, record
from .writer import write_vehicle_day

if TYPE_CHECKING:
    from curation.lake import Lake

__all__ = ["SynthSummary", "synthesize", "vehicle_id", "make_network", "vehicle_traits"]

_EPOCH = datetime.date(1970, 1, 1)
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class SynthSummary:
    """What :func:`synthesize` wrote.

    ``maneuver_seconds``: logged seconds per manoeuvre label (dropouts excluded);
    ``file_paths``: every Parquet file written, in write order; ``seconds``:
    wall-clock time taken.
    """

    rows: int
    logs: int
    vehicles: int
    dates: int
    files: int
    file_paths: tuple[str, ...]
    seconds: float
    maneuver_seconds: dict[str, float]

    def maneuver_share(self) -> dict[str, float]:
        """Share of logged time per manoeuvre (sums to 1)."""
        tot = sum(self.maneuver_seconds.values()) or 1.0
        return {k: v / tot for k, v in self.maneuver_seconds.items()}


def vehicle_id(v: int) -> str:
    """Identifier of vehicle number ``v`` (0-based)."""
    return f"veh{v:04d}"


def make_network(cfg: SynthConfig) -> RoadNetwork:
    """The city every vehicle of this config drives in (depends on ``seed`` only)."""
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(0,)))
    return build_network(cfg.grid_blocks, cfg.block_m, cfg.ring_margin_m, rng)


def vehicle_traits(cfg: SynthConfig, v: int) -> tuple[float, bool, Driver]:
    """(log rate Hz, has CAN columns, driving style) of vehicle ``v``.

    CAN equipment follows a low-discrepancy sequence so that about ``can_share``
    of any set of consecutive vehicles has it, independently of the fleet size.
    """
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(1, v)))
    rate = float(rng.uniform(cfg.log_rate_hz_min, cfg.log_rate_hz_max))
    has_can = ((v * _GOLDEN) % 1.0) < cfg.can_share
    drv = Driver(speed_factor=float(rng.uniform(0.92, 1.08)),
                 accel=cfg.accel_max_mps2 * float(rng.uniform(0.6, 1.0)),
                 decel=cfg.decel_comfort_mps2 * float(rng.uniform(0.65, 1.0)),
                 lat_accel=cfg.lateral_accel_max_mps2 * float(rng.uniform(0.7, 1.0)))
    return rate, has_can, drv


def _start_hour(rng: np.random.Generator) -> float:
    u = rng.random()
    if u < 0.3:
        h = rng.normal(8.0, 1.0)
    elif u < 0.55:
        h = rng.normal(12.5, 1.5)
    elif u < 0.85:
        h = rng.normal(17.5, 1.2)
    else:
        h = rng.uniform(6.0, 22.5)
    return float(np.clip(h, 5.0, 23.0))


def simulate_vehicle_day(net: RoadNetwork, cfg: SynthConfig, v: int, date: datetime.date,
                         rows_per_vehicle_day: float | None = None) -> list[LogArrays]:
    """All logs of vehicle ``v`` on ``date``, in time order."""
    rate, has_can, drv = vehicle_traits(cfg, v)
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(2, v, date.toordinal())))
    mean_s = cfg.drive_minutes_mean * 60.0
    sigma = 0.6
    if rows_per_vehicle_day is None:
        n = max(1, int(rng.poisson(cfg.drives_per_day_mean)))
        dur = np.exp(rng.normal(np.log(mean_s) - sigma ** 2 / 2, sigma, n))
        dur = np.clip(dur, cfg.drive_minutes_min * 60, cfg.drive_minutes_max * 60)
        cut = False
    else:
        total = rows_per_vehicle_day / rate
        n = max(1, int(round(total / mean_s)))
        w = np.exp(rng.normal(0.0, 0.3, n))
        dur = total * w / w.sum()
        cut = True
    starts = np.sort([_start_hour(rng) * 3600.0 for _ in range(n)])
    day0_us = (date - _EPOCH).days * 86_400_000_000
    logs: list[LogArrays] = []
    free_at = 0.0
    for k in range(n):
        t_start = max(float(starts[k]), free_at)
        if not cut and t_start + dur[k] > 86_000.0:
            break
        drive = plan_drive(net, rng, cfg, drv, t_start, float(dur[k]), 0.8 if cut else 0.6)
        t0_us = day0_us + int(round(t_start * 1e6))
        log = record(drive, t0_us, rate, has_can, cfg, rng, float(dur[k]) if cut else None)
        logs.append(log)
        free_at = t_start + drive.duration_s + float(rng.uniform(300, 1800))
        if cut and free_at > 86_000.0:
            free_at = t_start + drive.duration_s + 1.0
    return logs


def synthesize(lake_dir: str | os.PathLike | Lake, cfg: SynthConfig,
               progress: Callable[[int, int, str], None] | None = None) -> SynthSummary:
    """Simulate the fleet of ``cfg`` and write its drive logs under ``lake_dir`` (a folder, an
    object-store URL such as ``s3://bucket/lake``, or a :class:`~curation.lake.Lake`).

    Files: ``<lake>/drive_logs/date=YYYY-MM-DD/vehicle_id=<id>/part-00000.parquet``
    (one per vehicle per day; existing files of the same name are replaced).
    ``progress(done, total, what)`` is called after every vehicle-day.
    """
    t0 = time.perf_counter()
    net = make_network(cfg)
    total = cfg.vehicles * cfg.days
    per_vd = None if cfg.rows_target is None else cfg.rows_target / total
    rows = logs_n = 0
    paths: list[str] = []
    secs = np.zeros(len(MANEUVERS))
    done = 0
    for d in range(cfg.days):
        date = cfg.start + datetime.timedelta(days=d)
        for v in range(cfg.vehicles):
            vid = vehicle_id(v)
            logs = simulate_vehicle_day(net, cfg, v, date, per_vd)
            path = write_vehicle_day(lake_dir, date, vid, logs)
            paths.append(path)
            for lg in logs:
                rows += len(lg.timestamp_us)
                secs += np.bincount(lg.label, weights=lg.dt_s, minlength=len(MANEUVERS))
            logs_n += len(logs)
            done += 1
            if progress is not None:
                progress(done, total, f"{date.isoformat()} {vid}")
    return SynthSummary(rows=rows, logs=logs_n, vehicles=cfg.vehicles, dates=cfg.days,
                        files=len(paths), file_paths=tuple(paths),
                        seconds=time.perf_counter() - t0,
                        maneuver_seconds={m: float(s) for m, s in zip(MANEUVERS, secs, strict=True)})
