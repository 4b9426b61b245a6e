"""Shared test helpers: tiny hand-made drive logs laid out like a real lake."""

from __future__ import annotations

import datetime as dt
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

T0_US = 1_700_000_000_037_000  # deliberately 37 ms off the 500-ms grid

try:  # property-based tests: a bounded, deterministic profile by default, a long one on demand
    from hypothesis import HealthCheck, settings

    settings.register_profile("ci", max_examples=12, deadline=None, derandomize=True,
                              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    settings.register_profile("long", max_examples=400, deadline=None,
                              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
except ImportError:  # the core install has no test tools; the fuzz tests skip themselves
    pass


def write_log(
    lake: Path,
    cols: dict[str, object],
    *,
    date: str = "2024-01-01",
    vehicle: str | None = "v1",
    name: str = "part-00000.parquet",
) -> Path:
    """Write one Parquet file of drive-log rows under ``drive_logs/date=<date>/[vehicle_id=<v>/]``."""
    folder = lake / "drive_logs" / f"date={date}"
    if vehicle is not None:
        folder = folder / f"vehicle_id={vehicle}"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    pq.write_table(pa.table(cols), path)
    return path


def kinematic_log(
    log_id: str,
    t_s: np.ndarray,
    *,
    x0: float = 1000.0,
    y0: float = 2000.0,
    yaw0: float = 0.3,
    v0: float = 10.0,
    accel: float = 0.0,
    yaw_rate: float = 0.0,
    t0_us: int = T0_US,
    with_can: bool = False,
) -> dict[str, object]:
    """Rows of an exact unicycle drive sampled at times ``t_s`` (s, from t0): constant yaw rate and
    longitudinal acceleration (speed clipped at 0), positions integrated in closed form."""
    t = np.asarray(t_s, dtype=np.float64)
    v = np.maximum(v0 + accel * t, 0.0)
    # arc length: v0 t + a t²/2 until the stop, then constant
    t_stop = np.inf if accel >= 0 or v0 == 0 else v0 / -accel
    tc = np.minimum(t, t_stop)
    s = v0 * tc + 0.5 * accel * tc**2
    if yaw_rate == 0.0:
        yaw = np.full_like(t, yaw0)
        x = x0 + s * np.cos(yaw0)
        y = y0 + s * np.sin(yaw0)
    else:
        assert accel == 0.0, "closed form only for constant speed on a circle"
        yaw = yaw0 + yaw_rate * t
        r = v0 / yaw_rate
        x = x0 + r * (np.sin(yaw) - np.sin(yaw0))
        y = y0 - r * (np.cos(yaw) - np.cos(yaw0))
    cols: dict[str, object] = {
        "log_id": [log_id] * len(t),
        "timestamp_us": (t0_us + np.round(t * 1e6)).astype(np.int64),
        "x": x,
        "y": y,
        "yaw": np.angle(np.exp(1j * yaw)),  # wrapped to (-pi, pi] as loggers write it
    }
    if with_can:
        cols["speed"] = v
        cols["accel"] = np.where(v > 0, accel, 0.0)
        cols["yaw_rate"] = np.full_like(t, yaw_rate)
    return cols


@pytest.fixture
def lake(tmp_path: Path) -> Path:
    return tmp_path / "lake"


@pytest.fixture(scope="session")
def sim_lake(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small simulated fleet lake (drive logs only), shared read-only by the tests."""
    from curation.synth import SynthConfig, synthesize

    root = tmp_path_factory.mktemp("sim") / "lake"
    synthesize(root, SynthConfig(vehicles=4, days=2, seed=7, drive_minutes_mean=8.0))
    return root


@pytest.fixture(scope="session")
def ray_runtime():
    """One local Ray runtime (2 CPUs) for every test that needs it."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    yield
    ray.shutdown()


def day(s: str) -> dt.date:
    return dt.date.fromisoformat(s)


@pytest.fixture(scope="session")
def tagged_lake_src(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small clustered and tagged lake (≈ 6.5k states), built once per test session."""
    from curation.cluster.stage import run_cluster
    from curation.states import run_states
    from curation.synth import SynthConfig, synthesize

    root = tmp_path_factory.mktemp("tagged") / "lake"
    synthesize(root, SynthConfig(vehicles=2, days=2, seed=5, rows_target=60_000))
    run_states(root)
    run_cluster(root)
    return root


@pytest.fixture
def tagged_lake(tagged_lake_src: Path, tmp_path: Path) -> Path:
    """A private copy of the tables of ``tagged_lake_src`` (tests may write to it)."""
    import shutil

    dst = tmp_path / "lake"
    shutil.copytree(tagged_lake_src / "tables", dst / "tables")
    return dst


# ---- markers and the fast suite's duration budget ----------------------------------------------
#: A test that touches a lake on disk (any of these fixtures), runs a whole stage or job, or starts
#: the command in a new process is an integration test; every other test is a unit test (in memory, no files). ``-m unit`` runs the
#: unit tests alone.
LAKE_FIXTURES = frozenset({"lake", "sim_lake", "tagged_lake", "tagged_lake_src", "ray_runtime", "tmp_path",
                           "tmp_path_factory", "s3_server"})
INTEGRATION_DIRS = frozenset({"objectstore", "nightly", "experiment", "importers"})
#: modules whose tests start the ``curation`` command in a new process
INTEGRATION_FILES = frozenset({"test_packaging.py", "test_runtime.py", "test_cli.py", "test_docs.py"})
#: Budget of one unit test (seconds, call phase). Over it, the test is named at the end of the run;
#: with CURATION_TEST_BUDGET=strict the run fails.
UNIT_BUDGET_S = 5.0
_over_budget: list[tuple[str, float]] = []


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        path = Path(str(item.fspath))
        uses_lake = bool(LAKE_FIXTURES.intersection(getattr(item, "fixturenames", ())))
        if uses_lake or path.parent.name in INTEGRATION_DIRS or path.name in INTEGRATION_FILES:
            item.add_marker(pytest.mark.integration)
        else:
            item.add_marker(pytest.mark.unit)
        if "ray_runtime" in getattr(item, "fixturenames", ()):
            # one worker process runs every test of the local Ray runtime (pytest -n N --dist loadgroup)
            item.add_marker(pytest.mark.xdist_group("ray"))


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.when == "call" and "unit" in report.keywords and report.duration > UNIT_BUDGET_S:
        _over_budget.append((report.nodeid, report.duration))


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter, exitstatus: int,
                            config: pytest.Config) -> None:
    if _over_budget:
        terminalreporter.section(f"unit tests over the {UNIT_BUDGET_S:g} s budget")
        for nodeid, seconds in sorted(_over_budget, key=lambda x: -x[1]):
            terminalreporter.line(f"{seconds:7.2f} s  {nodeid}")


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    import os

    if _over_budget and os.environ.get("CURATION_TEST_BUDGET") == "strict" and exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
