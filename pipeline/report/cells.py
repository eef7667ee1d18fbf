"""Table cells of the run reports (`train.demo_report`, `train.kitti_report`): a JSON file that may
not exist yet, a fraction as a percentage, a number, with "-" for a missing or NaN value."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

__all__ = ["load_json", "pct", "num"]


def load_json(path: Path) -> Any:
    """The JSON in `path`, or None when there is no such file (a step of the run not done yet)."""
    return json.loads(path.read_text()) if path.is_file() else None


def _missing(value: Any) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def pct(value: Any) -> str:
    """A fraction as a percentage with one decimal, "-" when missing or NaN."""
    return "-" if _missing(value) else f"{100 * value:.1f}"


def num(value: Any, digits: int) -> str:
    """A number with `digits` decimals, "-" when missing or NaN."""
    return "-" if _missing(value) else f"{value:.{digits}f}"
