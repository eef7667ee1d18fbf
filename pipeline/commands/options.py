"""Options shared by the commands of both CLIs, and stage options built from config dataclasses.

Shared decorators (one spelling and one help text each): `json_option`, `device_option`,
`progress_option`.

`config_options` turns fields of a stage's frozen config dataclass into flags: the flag's default
is the field's default, its help the field's `metadata["help"]`, its type the field's annotation.
It also adds `--config FILE.toml` and `--set SECTION.KEY=VALUE` (pipeline.config_overrides, as in
`qseg-train fit`), which reach every field, also those without a flag.  The command receives one
`ConfigValues`; `values.build("labels", LabelConfig)` gives the validated config:

    dataclass defaults  <  --config FILE.toml  <  --set / flags   (a key given both ways is refused)
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import click
from click.core import ParameterSource

from pipeline.commands.cli_errors import PACKAGE_ERRORS
from pipeline.config_overrides import ConfigFileError, build_section, check_sections, read_sections
from pipeline.devices import DEVICE_HELP, resolve_device
from pipeline.sizes import parse_size

__all__ = ["json_option", "device_option", "progress_option", "FiniteFloat", "POSITIVE_FLOAT", "SizeType",
           "config_options", "ConfigValues", "flag_words", "with_flag_names", "config_file_option", "set_option"]


def json_option(what: str = "the summary") -> Callable:
    """`--json` (parameter `as_json`): print `what` as JSON instead of text."""
    return click.option("--json", "as_json", is_flag=True, help=f"Print {what} as JSON.")


def progress_option(what: str = "No progress bar.") -> Callable:
    """`--no-progress` (parameter `no_progress`)."""
    return click.option("--no-progress", is_flag=True, help=what)


def config_file_option(tables: str) -> Callable:
    """`--config FILE.toml` (parameter `config_file`) holding the `tables` of a command's config."""
    return click.option("--config", "config_file", type=click.Path(dir_okay=False, path_type=Path),
                        help=f"TOML file with {tables} tables of config fields.")


def set_option(example: str) -> Callable:
    """`--set SECTION.KEY=VALUE` (parameter `overrides`, repeatable), e.g. `example`."""
    return click.option("--set", "overrides", multiple=True, metavar="SECTION.KEY=VALUE",
                        help=f"Override one config value (repeatable), e.g. --set {example}.")


def _check_device(ctx: click.Context, param: click.Parameter, value: str) -> str:
    # A bad --device fails before any work, also with a backend or command path that never uses it.
    from pipeline.devices import DeviceError

    try:
        resolve_device(value, "--device")
    except DeviceError as err:
        raise click.ClickException(str(err)) from None
    return value


def device_option(what: str = "torch device") -> Callable:
    """`--device` (default auto: cuda if torch sees a GPU, else cpu), checked by pipeline.devices."""
    return click.option("--device", default="auto", show_default=True, callback=_check_device,
                        help=f"{what}: {DEVICE_HELP} (auto: cuda if available, else cpu).")


class FiniteFloat(click.ParamType):
    """A float option that must be finite (nan and inf pass every `x > 0` style check unnoticed
    or break what follows) and, with `positive=True`, > 0."""

    name = "float"

    def __init__(self, positive: bool = False) -> None:
        self.positive = positive

    def convert(self, value, param, ctx):
        if isinstance(value, float) and math.isfinite(value) and (value > 0 or not self.positive):
            return value
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if self.positive and number <= 0:
            self.fail(f"{value!r} must be > 0", param, ctx)
        return number


POSITIVE_FLOAT = FiniteFloat(positive=True)


class SizeType(click.ParamType):
    """WIDTHxHEIGHT (pipeline.sizes.parse_size) -> (width, height), or (height, width) with `hw`."""

    name = "size"

    def __init__(self, hw: bool = False) -> None:
        self.hw = hw

    def get_metavar(self, param, ctx=None) -> str:
        return "WIDTHxHEIGHT"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        from pipeline.errors import SizeError

        try:
            width, height = parse_size(value, param.opts[0] if param is not None else "size")
        except SizeError as err:
            self.fail(str(err), param, ctx)
        return (height, width) if self.hw else (width, height)


def flag_words(message: str, flags: Mapping[str, str]) -> str:
    """`message` (a config error: `frames_per_shard=0: must be >= 1`) with each name of `flags`
    replaced by its flag (`--frames-per-shard`), in the words of the command line."""
    for name, flag in flags.items():
        message = re.sub(rf"(?<![\w.-]){re.escape(name)}(?!\w)", flag, message)
    return message


def with_flag_names(message: str, ctx: click.Context | None = None) -> str:
    """`message` in flag words for the options of the running command (`ctx`, default: current)
    whose parameter is named after their flag (`--max-disparity` / `max_disparity`)."""
    ctx = ctx or click.get_current_context(silent=True)
    if ctx is None:
        return message
    flags = {}
    for param in ctx.command.params:
        if isinstance(param, click.Option) and param.name:
            flag = max(param.opts, key=len)
            if flag.lstrip("-").replace("-", "_") == param.name:  # not e.g. `--json` stored as `as_json`
                flags[param.name] = flag
    return flag_words(message, flags)


def _help(field: dataclasses.Field, cls: type) -> str:
    return field.metadata.get("help") or f"{cls.__name__}.{field.name} (see its docstring)."


def _default_text(value: Any) -> str | None:
    if isinstance(value, tuple) and len(value) == 2 and all(isinstance(v, int) for v in value):
        return f"{value[0]}x{value[1]}"
    return None


def _field_option(cls: type, field: dataclasses.Field, hint: Any, flag: str | None, param: str,
                  shown: str | None) -> tuple[list[str], dict[str, Any]]:
    """The click.option arguments for `field` of `cls`: default, help and type from the dataclass
    (`shown` replaces the default in the help, for a default the command decides)."""
    default = field.default if field.default is not dataclasses.MISSING else field.default_factory()
    kind = typing.get_args(hint)[0] if type(None) in typing.get_args(hint) else hint  # X | None -> X
    text = _help(field, cls)
    if kind is bool:
        # A flag says what differs from the default: --store-depth (default off), --no-x (default on).
        flag = flag or ("--no-" if default else "--") + field.name.replace("_", "-")
        return [flag, param], dict(is_flag=True, default=False, help=f"Turn off: {text}" if default else text)
    flag = flag or "--" + field.name.replace("_", "-")
    types = {float: FiniteFloat(), int: click.INT, str: click.STRING}
    kind_type = SizeType() if typing.get_origin(kind) is tuple else types.get(kind, click.STRING)
    show = shown or _default_text(default) or (default is not None)
    return [flag, param], dict(type=kind_type, default=default, show_default=show, help=text)


@dataclasses.dataclass(frozen=True)
class _Flag:
    section: str
    field: str
    flag: str
    param: str
    negated: bool  # a --no-x flag: given means field = False


@dataclasses.dataclass
class ConfigValues:
    """What the command line and --config said about each section (raw, before validation)."""

    raw: dict[str, dict[str, Any]]
    flags: Sequence[_Flag]  # every flag the command has for a config field
    given: Sequence[_Flag]  # those of them given on the command line
    sections: Mapping[str, type]

    def build(self, section: str, **defaults: Any) -> Any:
        """The validated config of `section`; `defaults` stand in for keys nobody set (e.g. a
        default that depends on another option).  An error names the flag where one exists."""
        cls = self.sections[section]
        try:
            return build_section(section, cls, {**defaults, **self.raw.get(section, {})})
        except PACKAGE_ERRORS as err:
            message = self.in_flag_words(str(err))
            culprit = self._culprit(section, defaults)
            if culprit is not None and culprit.flag not in message:  # say which flag, e.g. --image-gzip 0
                message = f"{culprit.flag} {self.raw[section][culprit.field]!r}: {message}"
            raise click.ClickException(message) from None

    def _culprit(self, section: str, defaults: Mapping[str, Any]) -> _Flag | None:
        """The first flag given for `section` whose value alone (over the defaults) is refused."""
        for f in self.given:
            if f.section == section:
                try:
                    build_section(section, self.sections[section], {**defaults, f.field: self.raw[section][f.field]})
                except PACKAGE_ERRORS:
                    return f
        return None

    def in_flag_words(self, message: str) -> str:
        """`message` with each flagged field's name (`frames_per_shard`) said as its flag
        (`--frames-per-shard`); --no-x flags keep the field's name (they say the opposite)."""
        return flag_words(message, {f.field: f.flag for f in self.flags if not f.negated})


def config_options(sections: Mapping[str, type], flags: Mapping[str, Sequence[str]],
                   rename: Mapping[str, str] | None = None, shown: Mapping[str, str] | None = None) -> Callable:
    """Decorator: for each `flags[section]` field of `sections[section]` one flag, plus `--config`
    and `--set` for every field.  `rename` maps "section.field" to another flag spelling, `shown`
    to the default the help names (for a default the command decides, see `ConfigValues.build`).

    Put it right above the function (the first decorator applied, so its flags come last in
    --help); the command receives `config: ConfigValues` instead of one argument per flag."""
    rename, shown = dict(rename or {}), dict(shown or {})

    def decorate(command: Callable) -> Callable:
        specs: list[_Flag] = []
        options: list[tuple[list[str], dict[str, Any]]] = []
        for section, names in flags.items():
            cls = sections[section]
            fields = {f.name: f for f in dataclasses.fields(cls)}
            hints = typing.get_type_hints(cls)
            for name in names:
                key, param = f"{section}.{name}", f"{section}__{name}"
                decls, attrs = _field_option(cls, fields[name], hints[name], rename.get(key), param, shown.get(key))
                negated = attrs.get("is_flag", False) and decls[0].startswith("--no-")
                specs.append(_Flag(section, name, decls[0], param, negated))
                options.append((decls, attrs))
        tables = " ".join(f"[{s}]" for s in sections)
        example = f"{next(iter(sections))}.KEY=VALUE, also for a field without a flag"

        @functools.wraps(command)
        def wrapper(*args, config_file, overrides, **kwargs):
            ctx = click.get_current_context()
            values = {spec: kwargs.pop(spec.param) for spec in specs}
            given = [spec for spec in specs if ctx.get_parameter_source(spec.param) == ParameterSource.COMMANDLINE]
            try:
                raw = read_sections(config_file, overrides)
                check_sections(raw, sections)
                for spec in given:
                    if spec.field in _set_keys(overrides, spec.section):
                        raise ConfigFileError(f"{spec.flag} and --set {spec.section}.{spec.field} both given")
                    raw.setdefault(spec.section, {})[spec.field] = not values[spec] if spec.negated else values[spec]
            except ConfigFileError as err:
                raise click.ClickException(str(err)) from None
            return command(*args, config=ConfigValues(raw, specs, given, sections), **kwargs)

        wrapper = set_option(example)(config_file_option(tables)(wrapper))  # bottom-up: listed last
        for decls, attrs in reversed(options):
            wrapper = click.option(*decls, **attrs)(wrapper)
        return wrapper

    return decorate


def _set_keys(overrides: Sequence[str], section: str) -> set[str]:
    """The keys of `section` that `--set` items name (`labels.close_max=3` -> {"close_max"})."""
    keys = set()
    for item in overrides:
        key = item.partition("=")[0].strip()
        prefix, _, name = key.partition(".")
        if prefix == section:
            keys.add(name)
    return keys
