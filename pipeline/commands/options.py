"""Options shared by the commands of both CLIs: one spelling and one help text each.

`json_option`, `device_option`, `progress_option`, `config_file_option`, `set_option`, and the
parameter types `FiniteFloat` / `POSITIVE_FLOAT` and `SizeType` (WIDTHxHEIGHT).  Flags built from
a config dataclass: pipeline/commands/config_flags.py.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import click

from pipeline.base.devices import DEVICE_HELP, resolve_device
from pipeline.base.sizes import parse_size

__all__ = ["json_option", "device_option", "progress_option", "config_file_option", "set_option", "FiniteFloat",
           "POSITIVE_FLOAT", "SizeType"]


def json_option(what: str = "the summary") -> Callable:
    """`--json` (parameter `as_json`): print `what` as JSON instead of text."""
    return click.option("--json", "as_json", is_flag=True, help=f"Print {what} as JSON.")


def progress_option(what: str = "No progress bar.") -> Callable:
    """`--no-progress` (parameter `no_progress`)."""
    return click.option("--no-progress", is_flag=True, help=what)


def config_file_option(tables: str) -> Callable:
    """`--config FILE.toml` (parameter `config_file`) holding the `tables` of a command's config."""
    return click.option("--config", "config_file", type=click.Path(dir_okay=False, path_type=Path),
                        help=f"TOML file with config fields under {tables}.")


def set_option(example: str, scope: str = "one config value") -> Callable:
    """`--set SECTION.KEY=VALUE` (parameter `overrides`, repeatable) for `scope`, e.g. `example`."""
    return click.option("--set", "overrides", multiple=True, metavar="SECTION.KEY=VALUE",
                        help=f"Set {scope} (repeatable), e.g. --set {example}.")


def _check_device(ctx: click.Context, param: click.Parameter, value: str) -> str:
    # A bad --device fails before any work, also with a backend or command path that never uses it.
    from pipeline.base.devices import DeviceError

    try:
        resolve_device(value, "--device")
    except DeviceError as err:
        raise click.ClickException(str(err)) from None
    return value


def device_option(what: str = "torch device") -> Callable:
    """`--device` (default auto: cuda if torch sees a GPU, else cpu), checked by pipeline.base.devices."""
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
    """WIDTHxHEIGHT (pipeline.base.sizes.parse_size) -> (width, height), or (height, width) with `hw`."""

    name = "size"

    def __init__(self, hw: bool = False) -> None:
        self.hw = hw

    def get_metavar(self, param, ctx=None) -> str:
        return "WIDTHxHEIGHT"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        from pipeline.base.errors import SizeError

        try:
            width, height = parse_size(value, param.opts[0] if param is not None else "size")
        except SizeError as err:
            self.fail(str(err), param, ctx)
        return (height, width) if self.hw else (width, height)
