"""Settings: one frozen dataclass per stage is the single source of each setting.

A setting is a field of a frozen dataclass, its unit in its name (``max_gap_s``), its default, its
help text and its bounds in the field's metadata::

    @dataclass(frozen=True)
    class StatesConfig:
        max_gap_s: float = setting(0.5, "longest gap between samples that is interpolated across", gt=0)

        def __post_init__(self) -> None:
            validate(self)          # types, bounds and choices of every field

From the class, and nothing else, come

- the command-line options (:func:`add_arguments`, :func:`from_args`): ``--max-gap-s``, with the
  help text and the default shown in ``--help``;
- the TOML section of the nightly job (:func:`from_mapping`): unknown keys and wrong types are errors;
- the reference table in the docs (:func:`reference_table`), which a test keeps current.

A plain ``dataclasses.field(default=..., metadata={"help": "..."})`` works too: every function here
reads only the metadata keys it knows (``help``, ``gt``, ``ge``, ``lt``, ``le``, ``choices``), so a
stage can declare its settings without importing this module.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import numbers
import operator
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

from curation.errors import ConfigError

T = TypeVar("T")

_BOUNDS: dict[str, tuple[Callable[[Any, Any], bool], str]] = {
    "gt": (operator.gt, ">"), "ge": (operator.ge, ">="), "lt": (operator.lt, "<"), "le": (operator.le, "<="),
}


def setting(default: Any, help: str, *, gt: float | None = None, ge: float | None = None,
            lt: float | None = None, le: float | None = None, choices: Iterable[Any] | None = None) -> Any:
    """A dataclass field that is a setting: its default, help text, bounds and allowed values."""
    meta: dict[str, Any] = {"help": help}
    for key, bound in (("gt", gt), ("ge", ge), ("lt", lt), ("le", le)):
        if bound is not None:
            meta[key] = bound
    if choices is not None:
        meta["choices"] = tuple(choices)
    return dataclasses.field(default=default, metadata=meta)


def settings_of(cls: type) -> list[dataclasses.Field[Any]]:
    """The fields of a settings class that have a default (the ones a user may set)."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    return [f for f in dataclasses.fields(cls) if f.init and _has_default(f)]


def _has_default(f: dataclasses.Field[Any]) -> bool:
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


def default_of(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _scalar(hint: Any) -> tuple[type, bool]:
    """(the scalar type of a hint, whether None is allowed): ``int | None`` -> (int, True)."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1:
            return _scalar(args[0])[0], True
    origin = typing.get_origin(hint)
    return (origin or hint), False


def check_value(owner: str, f: dataclasses.Field[Any], hint: Any, value: Any) -> Any:
    """``value`` for field ``f`` (of type ``hint``), checked; any integer (NumPy's too) is accepted where
    a float is expected, and returned as a Python float (an integer as a Python int). Raises ConfigError naming ``owner.field`` and the value."""
    kind, optional = _scalar(hint)
    name = f"{owner}.{f.name}"
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{name} must be set, got None")
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ConfigError(f"{name} must be a finite number, got {value!r}")
        value = float(value)
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        value = int(value)
    elif kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}")
    elif isinstance(kind, type) and not isinstance(value, kind):
        raise ConfigError(f"{name} must be a {kind.__name__}, got {value!r}")
    choices = f.metadata.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    for key, (ok, sign) in _BOUNDS.items():
        if key in f.metadata and not ok(value, f.metadata[key]):
            raise ConfigError(f"{name} must be {sign} {f.metadata[key]:g}, got {value!r}")
    return value


def section_of(cls: type) -> str:
    """The name of a settings class in the TOML file and in error messages: its ``SECTION``."""
    return str(getattr(cls, "SECTION", cls.__name__))


def validate(obj: Any) -> None:
    """Check every setting of a (frozen) dataclass instance; ints given for floats become floats."""
    cls = type(obj)
    hints = _types(cls)
    for f in settings_of(cls):
        value = check_value(section_of(cls), f, hints[f.name], getattr(obj, f.name))
        if value is not getattr(obj, f.name):
            object.__setattr__(obj, f.name, value)


def from_mapping(cls: type[T], values: Mapping[str, Any], where: str) -> T:
    """An instance of ``cls`` from a TOML table (``where`` names the file in messages): unknown keys
    are errors (a typo must not pass), and so is every value its validation rejects."""
    known = {f.name for f in settings_of(cls)}
    for key in values:
        if key not in known:
            raise ConfigError(f"{where}: unknown key {section_of(cls)}.{key} (known: {', '.join(sorted(known))})")
    try:
        return cls(**values)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


# ---- the command line ----------------------------------------------------------------------------
def flag_of(f: dataclasses.Field[Any]) -> str:
    return "--" + f.name.replace("_", "-")


def _show(value: Any) -> str:
    if isinstance(value, float) and (abs(value) >= 1e5 or 0 < abs(value) < 1e-3):
        return f"{value:g}".replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")
    return str(value)


def _bounds(f: dataclasses.Field[Any]) -> list[str]:
    out = [f"{sign} {f.metadata[k]:g}" for k, (_, sign) in _BOUNDS.items() if k in f.metadata]
    if "choices" in f.metadata:
        out.append("one of " + ", ".join(map(str, f.metadata["choices"])))
    return out


def add_arguments(parser: argparse.ArgumentParser, cls: type, *, required: Iterable[str] = (),
                  skip: Iterable[str] = ()) -> None:
    """One option per setting of ``cls``: ``--max-gap-s``; its help text ends with the default.

    The options default to None (not given), so :func:`from_args` keeps the class's defaults and
    its own validation for anything the user did not set."""
    required, skip = set(required), set(skip)
    hints = _types(cls)
    for f in settings_of(cls):
        if f.name in skip:
            continue
        kind, _ = _scalar(hints[f.name])
        if kind not in (int, float, str, bool):
            continue
        text = f.metadata.get("help", "")
        bounds = [b for b in _bounds(f) if not b.startswith("one of")]  # argparse shows the choices
        if bounds:
            text += f" ({', '.join(bounds)})"
        kw: dict[str, Any] = {"dest": f.name, "default": None}
        if kind is bool:
            kw["action"] = argparse.BooleanOptionalAction
        else:
            kw["type"] = _arg_type(kind)
            kw["metavar"] = f.name.rsplit("_", 1)[-1].upper() if kind is not str else None
        if "choices" in f.metadata:
            kw["choices"] = f.metadata["choices"]
            kw.pop("metavar", None)
        if f.name in required:
            kw["required"] = True
        else:
            text = f"{text} (default {_show(default_of(f))})" if text else f"default {_show(default_of(f))}"
        parser.add_argument(flag_of(f), help=text, **{k: v for k, v in kw.items() if v is not None or k == "default"})


def _arg_type(kind: type) -> Any:
    """A parser of one option's text that says what it expected (argparse prints the message)."""
    if kind not in (int, float):
        return kind
    what = "an integer" if kind is int else "a number"

    def parse(text: str) -> Any:
        try:
            return kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None

    parse.__name__ = kind.__name__
    return parse


def given(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The settings of ``cls`` that were given on the command line."""
    return {f.name: getattr(args, f.name) for f in settings_of(cls) if getattr(args, f.name, None) is not None}


def from_args(cls: type[T], args: argparse.Namespace, **overrides: Any) -> T:
    """An instance of ``cls``: its defaults, the options given, then ``overrides``."""
    return cls(**{**given(args, cls), **overrides})


# ---- the reference in the docs -------------------------------------------------------------------
def reference_table(cls: type, section: str | None = None, *, cli: bool = True) -> str:
    """A Markdown table of the settings of ``cls``: TOML key (``section.key``), option, default, meaning."""
    hints = _types(cls)
    head = "| setting | option | type | default | meaning |" if cli else "| setting | type | default | meaning |"
    lines = [head, "|---|---|---|---|---|" if cli else "|---|---|---|---|"]
    for f in settings_of(cls):
        kind, optional = _scalar(hints[f.name])
        key = f"{section}.{f.name}" if section else f.name
        type_text = getattr(kind, "__name__", str(kind)) + (" or none" if optional else "")
        meaning = f.metadata.get("help", "").replace("|", "\\|")
        bounds = _bounds(f)
        if bounds:
            meaning += f" ({'; '.join(bounds)})"
        cells = [f"`{key}`"] + ([f"`{flag_of(f)}`"] if cli else []) + [type_text, f"`{_show(default_of(f))}`", meaning]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
