"""Shared pieces of the commands' option handling: finite-number options and flag names in errors.

Config dataclasses name their fields (`frames_per_shard=0: must be >= 1`), but the user typed
`--frames-per-shard`; `with_flag_names` rewrites a config error in the words of the command line.
"""

from __future__ import annotations

import math
import re

import click

__all__ = ["FiniteFloat", "POSITIVE_FLOAT", "with_flag_names"]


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


def with_flag_names(message: str, ctx: click.Context | None = None) -> str:
    """`message` with each option's parameter name (`frames_per_shard`) replaced by its flag
    (`--frames-per-shard`), for the options of the running command (`ctx`, default: current)."""
    ctx = ctx or click.get_current_context(silent=True)
    if ctx is None:
        return message
    for param in ctx.command.params:
        if not isinstance(param, click.Option) or not param.name:
            continue
        flag = max(param.opts, key=len)
        if flag.lstrip("-").replace("-", "_") != param.name:
            continue  # e.g. `--json` stored as `as_json`: the name never appears in a config error
        message = re.sub(rf"(?<![\w.-]){re.escape(param.name)}(?!\w)", flag, message)
    return message
