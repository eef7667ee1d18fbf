"""Stage options built from a config dataclass: one flag per chosen field, plus --config / --set.

`config_options` turns fields of a stage's frozen config dataclass into flags: the flag's default
is the field's default, its help the field's `metadata["help"]`, its type the field's annotation.
It also adds `--config FILE.toml` and `--set SECTION.KEY=VALUE` (pipeline.base.config_overrides, as in
`qseg-train fit`), which reach every field, also those without a flag.  The command receives one
`ConfigValues`; `config.build("labels")` gives the validated LabelConfig:

    dataclass defaults  <  --config FILE.toml  <  --set / flags   (a key given both ways, or --set twice, is refused)

A new field is reachable by --set at once; to give it a flag, add its name to the command's list
of flagged fields and a `metadata={"help": ...}` to the field.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import typing
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import click
from click.core import ParameterSource

from pipeline.commands.cli_errors import PACKAGE_ERRORS
from pipeline.commands.options import FiniteFloat, SizeType, config_file_option, set_option
from pipeline.base.config_overrides import ConfigFileError, build_section, check_sections, parse_overrides, read_sections

__all__ = ["config_options", "ConfigValues", "flag_words"]


def flag_words(message: str, flags: Mapping[str, str]) -> str:
    """`message` (a config error: `frames_per_shard=0: must be >= 1`) with each name of `flags`
    replaced by its flag (`--frames-per-shard`), in the words of the command line."""
    for name, flag in flags.items():
        message = re.sub(rf"(?<![\w.-]){re.escape(name)}(?!\w)", flag, message)
    return message


def _help(field: dataclasses.Field, cls: type) -> str:
    return field.metadata.get("help") or f"{cls.__name__}.{field.name} (see its docstring)."


def _default_text(value: Any) -> str | None:
    if isinstance(value, tuple) and len(value) == 2 and all(isinstance(v, int) for v in value):
        return f"{value[0]}x{value[1]}"
    return None


def _field_option(cls: type, field: dataclasses.Field, hint: Any, flag: str | None, param: str,
                  shown: str | None, kind_type: click.ParamType | None) -> tuple[list[str], dict[str, Any]]:
    """The click.option arguments for `field` of `cls`: default, help and type from the dataclass
    (`shown` replaces the default in the help, `kind_type` the type the annotation gives)."""
    default = field.default if field.default is not dataclasses.MISSING else field.default_factory()
    kind = typing.get_args(hint)[0] if type(None) in typing.get_args(hint) else hint  # X | None -> X
    text = _help(field, cls)
    if kind is bool:
        # A flag says what differs from the default: --store-depth (default off), --no-x (default on).
        flag = flag or ("--no-" if default else "--") + field.name.replace("_", "-")
        return [flag, param], dict(is_flag=True, default=False, help=f"Turn off: {text}" if default else text)
    flag = flag or "--" + field.name.replace("_", "-")
    types = {float: FiniteFloat(), int: click.INT, str: click.STRING}
    if kind_type is None:
        kind_type = SizeType() if typing.get_origin(kind) is tuple else types.get(kind, click.STRING)
    if isinstance(kind_type, SizeType) and default is not None:  # shown and parsed as WIDTHxHEIGHT text
        default = shown or _default_text(default)
        shown = None
    show = shown or (default is not None)
    return [flag, param], dict(type=kind_type, default=default, show_default=show, help=text)


def _shown(values: Mapping[str, Any]) -> str:
    """How the command line spelled an own flag's values: width and height as WIDTHxHEIGHT."""
    if set(values) == {"width", "height"}:
        return f"{values['width']}x{values['height']}"
    return " ".join(repr(v) for v in values.values())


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
    set_keys: Mapping[str, frozenset[str]] = dataclasses.field(default_factory=dict)  # fields --set names

    def build(self, section: str, flagged: Mapping[str, tuple[str, Any]] | None = None, **defaults: Any) -> Any:
        """The validated config of `section`; `defaults` stand in for keys nobody set (e.g. a
        default that depends on another option).  `flagged`: field -> (flag, value) of the
        command's own options given on the command line (synth's --size sets width and height):
        they win over --config, and --set of the same field is refused, as for the generated
        flags.  An error names the flag where one exists."""
        cls = self.sections[section]
        flagged = dict(flagged or {})
        for name, (flag, _value) in flagged.items():
            if name in self.set_keys.get(section, ()):
                raise click.ClickException(f"{flag} and --set {section}.{name} both given")
        values = {**defaults, **self.raw.get(section, {}), **{k: v for k, (_f, v) in flagged.items()}}
        try:
            return build_section(section, cls, values)
        except PACKAGE_ERRORS as err:
            message = self.in_flag_words(str(err))
            culprit = self._culprit(section, defaults, flagged)
            if culprit is not None and culprit[0] not in message:  # say which flag, e.g. --image-gzip 0
                flag, shown = culprit
                before, named, after = message.partition(f"{shown}: ")
                # "size 7x5: each side ..." from --size 7x5 -> "--size 7x5: each side ...", the value once
                message = f"{flag} {shown}: {after if named and len(before.split()) <= 1 else message}"
            raise click.ClickException(message) from None

    def _culprit(self, section: str, defaults: Mapping[str, Any],
                 flagged: Mapping[str, tuple[str, Any]]) -> tuple[str, str] | None:
        """(flag, its value as typed) of the first flag given for `section` whose value alone (over
        the defaults) is refused; the command's own flags (`flagged`, e.g. --size for width and
        height) count as one flag each."""
        own: dict[str, dict[str, Any]] = {}
        for name, (flag, value) in flagged.items():
            own.setdefault(flag, {})[name] = value
        candidates = [(f.flag, repr(self.raw[section][f.field]), {f.field: self.raw[section][f.field]})
                      for f in self.given if f.section == section]
        candidates += [(flag, _shown(values), values) for flag, values in own.items()]
        for flag, shown, values in candidates:
            try:
                build_section(section, self.sections[section], {**defaults, **values})
            except PACKAGE_ERRORS:
                return flag, shown
        return None

    def in_flag_words(self, message: str) -> str:
        """`message` with each flagged field's name (`frames_per_shard`) said as its flag
        (`--frames-per-shard`); --no-x flags keep the field's name (they say the opposite)."""
        return flag_words(message, {f.field: f.flag for f in self.flags if not f.negated})


def config_options(sections: Mapping[str, type], flags: Mapping[str, Sequence[str]], example: str,
                   rename: Mapping[str, str] | None = None, shown: Mapping[str, str] | None = None,
                   types: Mapping[str, click.ParamType] | None = None) -> Callable:
    """Decorator: for each `flags[section]` field of `sections[section]` one flag, plus `--config`
    and `--set` for every field (`example`: one --set item for --help).  Keyed "section.field":
    `rename` gives another flag spelling, `shown` the default the help names (for a default the
    command decides, see `ConfigValues.build`), `types` a click type narrower than the
    annotation's (a choice, > 0).

    Put it right above the function (the first decorator applied, so its flags come last in
    --help); the command receives `config: ConfigValues` instead of one argument per flag."""
    rename, shown, types = dict(rename or {}), dict(shown or {}), dict(types or {})

    def decorate(command: Callable) -> Callable:
        specs: list[_Flag] = []
        options: list[tuple[list[str], dict[str, Any]]] = []
        for section, names in flags.items():
            cls = sections[section]
            fields = {f.name: f for f in dataclasses.fields(cls)}
            hints = typing.get_type_hints(cls)
            for name in names:
                key, param = f"{section}.{name}", f"{section}__{name}"
                decls, attrs = _field_option(cls, fields[name], hints[name], rename.get(key), param, shown.get(key),
                                             types.get(key))
                negated = attrs.get("is_flag", False) and decls[0].startswith("--no-")
                specs.append(_Flag(section, name, decls[0], param, negated))
                options.append((decls, attrs))
        tables = " ".join(f"[{s}]" for s in sections)

        @functools.wraps(command)
        def wrapper(*args, config_file, overrides, **kwargs):
            ctx = click.get_current_context()
            values = {spec: kwargs.pop(spec.param) for spec in specs}
            given = [spec for spec in specs if ctx.get_parameter_source(spec.param) == ParameterSource.COMMANDLINE]
            try:
                raw = read_sections(config_file, overrides)
                check_sections(raw, sections)
                by_set = parse_overrides(overrides)  # what --set alone names, per section
                for spec in given:
                    if spec.field in by_set.get(spec.section, {}):
                        raise ConfigFileError(f"{spec.flag} and --set {spec.section}.{spec.field} both given")
                    raw.setdefault(spec.section, {})[spec.field] = not values[spec] if spec.negated else values[spec]
            except ConfigFileError as err:
                raise click.ClickException(str(err)) from None
            set_keys = {s: frozenset(v) for s, v in by_set.items()}
            return command(*args, config=ConfigValues(raw, specs, given, sections, set_keys), **kwargs)

        # Decorators apply bottom-up and click lists the last applied first: the fields, --config, --set.
        wrapper = set_option(example, f"any field of {tables}, also one without a flag")(wrapper)
        wrapper = config_file_option(tables)(wrapper)
        for decls, attrs in reversed(options):
            wrapper = click.option(*decls, **attrs)(wrapper)
        return wrapper

    return decorate

