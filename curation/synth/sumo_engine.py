"""Fleet simulation on a SUMO road network: random trips → ``sumo`` → FCD → drive logs.

>>> from curation.synth.sumo_engine import example_network, simulate_sumo   # doctest: +SKIP
>>> net = example_network("grid.net.xml")                                   # doctest: +SKIP
>>> simulate_sumo("lake", net, vehicles=20, days=2)                         # doctest: +SKIP

For each day ``d``: ``tools/randomTrips.py`` (seeded with ``seed + d``) writes trips departing
over ``[0, hours_per_day · 3600)`` s with a period chosen so that about ``vehicles`` vehicles are
in the network at once (Little's law: period = estimated trip time / vehicles); ``sumo`` runs
them at 10 Hz (``--step-length 0.1``) writing floating-car data with accelerations; then
:func:`curation.importers.import_sumo` imports that FCD with start = the day at 08:00 UTC and
``vehicle_prefix = f"d{d}-"``, so each day lands in its own ``date=`` partition.

SUMO is not a dependency: ``pip install -c constraints.txt 'curation[sumo]'`` (the
``eclipse-sumo`` wheel), or a system install (``SUMO_HOME`` or ``sumo`` on PATH).
"""

from __future__ import annotations

import datetime as dt
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from curation.errors import InputError
from curation.importers import ImportSummary, import_sumo
from curation.lake import Lake
from curation.progress import ProgressFn, null_progress

__all__ = ["simulate_sumo", "example_network", "find_sumo", "SumoInstall", "INSTALL_HINT"]

INSTALL_HINT = "install it with: pip install -c constraints.txt 'curation[sumo]' (or set SUMO_HOME)"
STEP_LENGTH_S = 0.1  # 10 Hz, like the fleet's logs
DAY_START = dt.time(8, 0)
_MEAN_SPEED_MS = 5.0  # urban average with signals and queues, for the trip-time estimate
_TIMEOUT_S = 3600


@dataclass(frozen=True)
class SumoInstall:
    """Where SUMO's programs are."""

    home: Path
    sumo: Path
    netgenerate: Path
    random_trips: Path


def _candidates() -> list[Path]:
    homes: list[Path] = []
    try:
        import sumo  # the eclipse-sumo wheel  # type: ignore[import-not-found]

        homes.append(Path(sumo.SUMO_HOME))
    except Exception:  # noqa: BLE001 - not installed, or a broken install: try the others
        pass
    if os.environ.get("SUMO_HOME"):
        homes.append(Path(os.environ["SUMO_HOME"]))
    exe = shutil.which("sumo")
    if exe:
        homes.append(Path(exe).resolve().parent.parent)
        homes.append(Path("/usr/share/sumo"))  # Debian/Ubuntu: binaries in /usr/bin, tools here
    return homes


def find_sumo() -> SumoInstall:
    """The SUMO installation to use, or :class:`InputError` saying how to install one.

    Looked up in order: the ``sumo`` Python package (``sumo.SUMO_HOME``), ``$SUMO_HOME``, then
    ``sumo`` on PATH (tools from ``<prefix>/share/sumo`` or ``/usr/share/sumo``)."""
    on_path = {name: shutil.which(name) for name in ("sumo", "netgenerate")}
    for home in _candidates():
        bins = {n: home / "bin" / n for n in ("sumo", "netgenerate")}
        bins = {n: p if p.is_file() else (Path(on_path[n]) if on_path[n] else p) for n, p in bins.items()}
        trips = next((t for t in (home / "tools" / "randomTrips.py",
                                  home / "share" / "sumo" / "tools" / "randomTrips.py") if t.is_file()), None)
        if all(p.is_file() for p in bins.values()) and trips is not None:
            return SumoInstall(trips.parent.parent, bins["sumo"], bins["netgenerate"], trips)
    raise InputError(f"SUMO not found (no sumo Python package, SUMO_HOME or sumo on PATH); {INSTALL_HINT}")


def _run(cmd: list[str], install: SumoInstall, cwd: Path, what: str) -> None:
    env = dict(os.environ, SUMO_HOME=str(install.home))
    try:
        subprocess.run(cmd, cwd=cwd, env=env, check=True, capture_output=True, text=True, timeout=_TIMEOUT_S)
    except subprocess.CalledProcessError as exc:
        tail = (exc.stderr or exc.stdout or "").strip().splitlines()[-3:]
        raise InputError(f"{what} failed (exit {exc.returncode}): {' | '.join(tail)}") from exc
    except subprocess.TimeoutExpired as exc:
        raise InputError(f"{what} ran longer than {_TIMEOUT_S} s") from exc


def example_network(path: str | os.PathLike[str], seed: int = 0) -> Path:
    """Write a small city grid to ``path`` (a ``.net.xml``) and return it: 5 × 5 junctions 150 m
    apart, two lanes each way, traffic lights guessed at the busier junctions."""
    install = find_sumo()
    out = Path(path).expanduser().resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    _run([str(install.netgenerate), "--grid", "--grid.number", "5", "--grid.length", "150",
          "--default.lanenumber", "2", "--default.speed", "13.89", "--tls.guess", "--tls.guess.threshold", "40",
          "--no-turnarounds.tls", "--seed", str(int(seed)), "-o", str(out)],
         install, out.parent, "netgenerate")
    return out


def _period(net: Path, vehicles: int) -> tuple[float, float, float]:
    """(departure period s, estimated trip time s, minimum trip distance m) so that about
    ``vehicles`` are on the road."""
    width = height = 1000.0
    try:
        for _, el in ET.iterparse(net, events=("start",)):
            if el.tag == "location":
                x0, y0, x1, y1 = (float(v) for v in el.get("convBoundary", "").split(","))
                width, height = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
                break
    except (ET.ParseError, ValueError, OSError) as exc:
        raise InputError(f"cannot read SUMO network {net}: {exc}") from exc
    # random points in a rectangle are (w + h) / 3 apart along a grid, on average; plus a start-up
    trip_s = (width + height) / 3.0 / _MEAN_SPEED_MS + 30.0
    return max(trip_s / vehicles, 0.01), trip_s, min(300.0, (width + height) / 4.0)


def simulate_sumo(
    lake: str | os.PathLike[str],
    net_file: str | os.PathLike[str],
    *,
    vehicles: int = 20,
    days: int = 1,
    start: dt.date = dt.date(2024, 1, 1),
    seed: int = 0,
    hours_per_day: float = 1.0,
    progress: ProgressFn | None = None,
) -> ImportSummary:
    """Simulate ``days`` days of about ``vehicles`` concurrent vehicles on ``net_file`` and import
    them into ``lake`` (one ``date=`` partition a day, from ``start``, at 08:00 UTC).

    Returns one :class:`ImportSummary` (``source="sumo-sim"``) summing the days' imports; its
    ``notes`` hold the network, the SUMO home, the departure period and each day's counts.
    Raises :class:`InputError` when SUMO is not installed, the network is missing, or a SUMO
    program fails. Deterministic for a given SUMO version and ``seed`` (day d uses ``seed + d``).
    """
    if isinstance(vehicles, bool) or not isinstance(vehicles, int) or vehicles <= 0:
        raise InputError(f"vehicles must be a positive integer, got {vehicles!r}")
    if isinstance(days, bool) or not isinstance(days, int) or days <= 0:
        raise InputError(f"days must be a positive integer, got {days!r}")
    if not (hours_per_day > 0 and hours_per_day <= 24):
        raise InputError(f"hours_per_day must be in (0, 24], got {hours_per_day!r}")
    if isinstance(start, str):
        start = dt.date.fromisoformat(start)
    net = Path(net_file).expanduser().resolve()
    if not net.is_file():
        raise InputError(f"SUMO network {net} not found")
    install = find_sumo()
    progress = progress or null_progress
    end_s = int(round(hours_per_day * 3600))
    t0 = time.perf_counter()
    period, trip_s, min_dist = _period(net, vehicles)
    total = ImportSummary(source="sumo-sim", lake=Lake(lake).url)
    per_day: list[dict[str, object]] = []
    progress(0, days, "sumo days")
    with tempfile.TemporaryDirectory(prefix="curation-sumo-") as tmp:
        work = Path(tmp)
        for d in range(days):
            day_seed = int(seed) + d
            trips, fcd = work / f"d{d}.trips.xml", work / f"fcd-{d}.xml"
            _run([sys.executable, str(install.random_trips), "-n", str(net), "-o", str(trips),
                  "--seed", str(day_seed), "--begin", "0", "--end", str(end_s), "--period", f"{period:.4f}",
                  "--fringe-factor", "5", "--min-distance", f"{min_dist:.0f}", "--prefix", "t", "--validate"],
                 install, work, "randomTrips.py")
            _run([str(install.sumo), "--net-file", str(net), "--route-files", str(trips),
                  "--fcd-output", str(fcd), "--fcd-output.acceleration", "--step-length", str(STEP_LENGTH_S),
                  "--seed", str(day_seed), "--begin", "0", "--end", str(end_s), "--no-step-log",
                  "--no-warnings", "--ignore-route-errors", "--time-to-teleport", "300",
                  "--lanechange.duration", "3"],
                 install, work, "sumo")
            day = start + dt.timedelta(days=d)
            s = import_sumo(fcd, lake, start=dt.datetime.combine(day, DAY_START, tzinfo=dt.UTC),
                            vehicle_prefix=f"d{d}-")
            fcd.unlink(missing_ok=True)
            total.rows += s.rows
            total.logs += s.logs
            total.files += s.files
            total.dates += s.dates
            total.removed += s.removed
            for reason, n in s.skipped.items():
                total.skip(reason, None, n)
            per_day.append({"date": day.isoformat(), "seed": day_seed, "rows": s.rows, "logs": s.logs,
                            "vehicles": s.notes.get("vehicles"), "record": s.record})
            progress(d + 1, days, "sumo days")
    total.files = sorted(set(total.files))
    total.dates = sorted(set(total.dates))
    total.notes.update(net=str(net), sumo_home=str(install.home), period_s=round(period, 4),
                       est_trip_s=round(trip_s, 1), end_s=end_s, step_length_s=STEP_LENGTH_S, days=per_day)
    total.seconds = time.perf_counter() - t0
    return total
