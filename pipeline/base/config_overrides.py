"""`--config FILE.toml` and `--set SECTION.KEY=VALUE`: config dataclasses from a file plus overrides.

Both CLIs describe a run as named sections, each a frozen config dataclass (`qseg-train fit`:
[data] [model] [optim] [run]; `qseg-pipeline labels`: [labels] [run]).  This module is the generic
part, shared by both:

    raw = read_sections("run.toml", ["optim.lr=3e-4", "data.shards=d"])  # {"optim": {"lr": 0.0003}, ...}
    optim = build_section("optim", OptimConfig, raw.get("optim", {}))    # typed, validated, frozen

Values are TOML (`3e-4`, `true`, `[1, 2]`, `"x"`); a bare word is a string (`data/shards`), and
`none` sets an optional field (annotated `X | None`) to None.  A tuple of numbers may also be given
as `16,16,8`; a tuple of strings (paths) only as a TOML list, since a path may hold a comma.  Values are converted to the field's
annotated type (TOML lists -> tuples, an int where a float is wanted -> float); anything that does
not fit is a ConfigFileError naming `section.key` and the cause.  The dataclass itself then checks
ranges and raises its own package's config error.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
import typing
from pathlib import Path
from typing import Any, Iterable

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

from pipeline.base.errors import ConfigFileError

__all__ = ["ConfigFileError", "parse_value", "parse_overrides", "read_sections", "check_sections", "build_section",
           "coerce", "non_finite_field", "NONE_WORD"]

# The word that sets an optional field to None (TOML has no null).
NONE_WORD = "none"


def parse_value(text: str) -> Any:
    """A TOML value (`3e-4`, `true`, `[1, 2]`, `"x"`), or the raw text as a string (`data/shards`)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_overrides(items: Iterable[str]) -> dict[str, dict[str, Any]]:
    """`["optim.lr=3e-4", "data.shards=d"]` -> `{"optim": {"lr": 0.0003}, "data": {"shards": "d"}}`.

    A key given twice is refused (ConfigFileError naming it), never silently the last one."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name:
            raise ConfigFileError(f"override {item!r}: expected SECTION.KEY=VALUE, e.g. optim.lr=3e-4")
        name = name.strip()
        if name in out.get(section, {}):
            raise ConfigFileError(f"--set {section}.{name} given twice ({section}.{name}="
                                  f"{out[section][name]!r} and {item!r}); give it once")
        out.setdefault(section, {})[name] = parse_value(text.strip())
    return out


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigFileError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        cause = getattr(exc, "strerror", None) or exc
        raise ConfigFileError(f"{path}: cannot read the config file ({cause})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigFileError(f"{path}: not valid TOML ({exc})") from None


def read_sections(path: str | Path | None = None, overrides: Iterable[str] = ()) -> dict[str, dict[str, Any]]:
    """The TOML file at `path` (optional) with the `SECTION.KEY=VALUE` overrides applied on top:
    `{section: {key: raw value}}`, not yet typed or validated (see `build_section`)."""
    raw: dict[str, Any] = _read_toml(Path(path)) if path is not None else {}
    for section, values in parse_overrides(overrides).items():
        if not isinstance(raw.setdefault(section, {}), dict):
            raise ConfigFileError(f"[{section}] in {path} is not a table")
        raw[section].update(values)
    return raw


def check_sections(raw: dict[str, Any], known: Iterable[str]) -> None:
    """ConfigFileError naming any section of `raw` that is not one of `known`."""
    known = list(known)
    unknown = set(raw) - set(known)
    if unknown:
        raise ConfigFileError(f"unknown config section(s) {sorted(unknown)}; known: {known}")


def _optional(hint: Any) -> Any | None:
    """X for a hint `X | None` (or Optional[X]), else None."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(hint)) == 2:
            return args[0]
    return None


def coerce(key: str, value: Any, hint: Any) -> Any:
    """Convert a TOML/override value to the field's annotated type (lists -> tuples, int -> float,
    `none` -> None for an optional field); ConfigFileError naming `key` when it does not fit."""
    inner = _optional(hint)
    if inner is not None:
        if value is None or (isinstance(value, str) and value.strip().lower() == NONE_WORD):
            return None
        return coerce(key, value, inner)
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        item = args[0] if len(set(args)) == 1 else Any
        # `--set model.decoder_channels=16,16,8`: each item is a TOML value.  Not for strings: a path
        # may hold a comma (`--set data.shards=runs/a,b` is one folder; several: ["a", "b"]).
        if isinstance(value, str) and item is not str:
            value = [parse_value(v.strip()) for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            value = [value]
        return tuple(coerce(key, v, item) for v in value)
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint is bool and not isinstance(value, bool):
        raise ConfigFileError(f"{key}={value!r}: expected true or false")
    if hint in (int, float) and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise ConfigFileError(f"{key}={value!r}: expected a number ({hint.__name__})")
    if hint is int and isinstance(value, float):
        raise ConfigFileError(f"{key}={value!r}: expected an integer")
    if hint is float and not math.isfinite(value):  # inf/nan pass every range check and poison what follows
        raise ConfigFileError(f"{key}={value!r}: must be a finite number")
    if hint is str and not isinstance(value, str):
        raise ConfigFileError(f"{key}={value!r}: expected a string")
    return value


def build_section(name: str, cls: type, raw: dict[str, Any]) -> Any:
    """The config dataclass `cls` of section `name` from `{key: raw value}` (an instance passes as is).

    Unknown keys and values of the wrong type raise ConfigFileError; the dataclass's own range
    checks raise its package's config error (LabelConfigError, TrainConfigError, ...)."""
    if isinstance(raw, cls):
        return raw
    if not isinstance(raw, dict):
        raise ConfigFileError(f"[{name}] must be a table of key = value, got {raw!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(raw) - names
    if unknown:
        raise ConfigFileError(f"unknown key(s) {sorted(f'{name}.{k}' for k in unknown)}; "
                              f"[{name}] has {sorted(names)}")
    values = {k: coerce(f"{name}.{k}", v, hints.get(k, Any)) for k, v in raw.items()}
    try:
        return cls(**values)
    except TypeError as exc:  # e.g. a field that takes no value of this shape
        raise ConfigFileError(f"[{name}]: {exc}") from exc


def non_finite_field(config: Any) -> str | None:
    """The name of the first float field (or tuple of floats) of dataclass `config` holding inf or
    nan, else None: comparisons with nan are all False, so range checks alone let it through."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        items = value if isinstance(value, tuple) else (value,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in items):
            return f.name
    return None
