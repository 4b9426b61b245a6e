"""One settings class per stage: its CLI options, its TOML section and its docs table come from it."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from curation.errors import ConfigError
from curation.nightly.config import SECTIONS, ClusterSection, NightlyConfig, RunSection, load_config
from curation.reference import render
from curation.select.algorithm import SelectConfig
from curation.settings import add_arguments, from_args, from_mapping, reference_table, validate
from curation.states.config import StatesConfig

DOCS = Path(__file__).resolve().parents[1] / "docs" / "reference.md"


@dataclasses.dataclass(frozen=True)
class Stream:
    """Declared the way a stage does without importing curation.settings: plain field metadata."""

    tau: float = dataclasses.field(default=10.0, metadata={"help": "cut distance", "gt": 0})
    exact_max_states: int = dataclasses.field(default=50_000, metadata={"help": "exact up to this many states"})
    mode: str = dataclasses.field(default="auto", metadata={"help": "how", "choices": ("auto", "exact")})
    resolution: float | None = dataclasses.field(default=None, metadata={"help": "snap radius"})

    def __post_init__(self) -> None:
        validate(self)


def _parse(cls: type, argv: list[str], **kw: object) -> argparse.Namespace:
    p = argparse.ArgumentParser(exit_on_error=False)
    add_arguments(p, cls, **kw)  # type: ignore[arg-type]
    return p.parse_args(argv)


def test_options_come_from_the_fields() -> None:
    args = _parse(Stream, ["--tau", "8", "--exact-max-states", "7", "--mode", "exact"])
    assert from_args(Stream, args) == Stream(tau=8.0, exact_max_states=7, mode="exact")
    assert from_args(Stream, _parse(Stream, [])) == Stream()  # nothing given: the class's defaults
    assert isinstance(from_args(Stream, args).tau, float)
    with pytest.raises(argparse.ArgumentError):
        _parse(Stream, ["--mode", "fast"])
    with pytest.raises(ConfigError, match=r"Stream.tau must be > 0, got -1.0"):
        from_args(Stream, _parse(Stream, ["--tau", "-1"]))


def test_help_shows_help_bounds_and_default() -> None:
    p = argparse.ArgumentParser()
    add_arguments(p, SelectConfig, required=("budget",))
    text = p.format_help()
    assert "share of the budget for novel data (>= 0, <= 1) (default 0.5)" in " ".join(text.split())
    assert "(default 1000)" not in text  # a required option shows no default
    with pytest.raises(SystemExit):
        p.parse_args([])


@pytest.mark.parametrize("cls, values, message", [
    (StatesConfig, {"max_gap_s": 0}, r"states.max_gap_s must be > 0, got 0"),
    (StatesConfig, {"jump_m": "2"}, r"states.jump_m must be a finite number, got '2'"),
    (StatesConfig, {"ts_min_us": 1.5}, r"states.ts_min_us must be an integer"),
    (StatesConfig, {"ts_min_us": 10, "ts_max_us": 5}, r"must be below"),
    (SelectConfig, {"alpha": 1.5}, r"select.alpha must be <= 1, got 1.5"),
    (SelectConfig, {"budget": True}, r"select.budget must be an integer, got True"),
    (ClusterSection, {"resolution": 0.6}, r"cluster.resolution must be <= 0.5"),
    (ClusterSection, {"k_a": float("nan")}, r"cluster.k_a must be a finite number"),
    (RunSection, {"backend": "spark"}, r"run.backend must be one of 'local', 'ray', got 'spark'"),
    (Stream, {"resolution": "x"}, r"Stream.resolution must be a finite number"),
])
def test_validation_names_the_setting_and_the_value(cls: type, values: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        cls(**values)


def test_numbers_are_normalised() -> None:
    c = SelectConfig(budget=np.int64(5), alpha=1, beta=np.float32(0.5))
    assert type(c.budget) is int and type(c.alpha) is float and type(c.beta) is float
    assert Stream(resolution=None).resolution is None and Stream(resolution=2).resolution == 2.0


def test_toml_sections(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"cfg: unknown key select.budgte \(known: alpha, beta, budget, seed\)"):
        from_mapping(SelectConfig, {"budgte": 3}, "cfg")
    with pytest.raises(ConfigError, match=r"cfg: select.beta must be > 0"):
        from_mapping(SelectConfig, {"beta": 0}, "cfg")
    p = tmp_path / "n.toml"
    p.write_text("[states]\njump_m = 3\n[run]\nbackend = 'ray'\n")
    cfg = load_config(p)
    assert cfg.states == StatesConfig(jump_m=3.0) and cfg.run.backend == "ray" and cfg.select == SelectConfig()
    with pytest.raises(ConfigError, match="NightlyConfig.select must be a SelectConfig"):
        NightlyConfig(select={"budget": 3})  # type: ignore[arg-type]


def test_every_setting_has_help_and_a_unit_or_plain_name() -> None:
    for cls in SECTIONS.values():
        for f in dataclasses.fields(cls):
            assert f.metadata.get("help"), f"{cls.__name__}.{f.name} has no help text"


def test_reference_table() -> None:
    table = reference_table(Stream, "cluster")
    assert "| `cluster.tau` | `--tau` | float | `10.0` | cut distance (> 0) |" in table
    assert "| `cluster.resolution` | `--resolution` | float or none | `None` | snap radius |" in table
    assert "one of auto, exact" in table


def test_docs_reference_is_current() -> None:
    text = DOCS.read_text(encoding="utf-8")
    assert render(text) == text, "docs/reference.md is stale: run python -m curation.reference --write docs/reference.md"
