"""The labels package's exceptions: one base, `LabelsError`, that every error raised here derives from.

Each error also keeps the builtin it always was (ValueError: bad input), so code that catches the
builtin behaves as before; the CLIs catch the package bases only (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

__all__ = ["LabelsError", "LabelConfigError", "FrameError"]


class LabelsError(Exception):
    """Base of every error the labels package raises; the message names the value and the cause."""


class LabelConfigError(LabelsError, ValueError):
    """A labels configuration value out of range (the message names the field and the value)."""


class FrameError(LabelsError, ValueError):
    """Bad input for one frame (missing or corrupt file, malformed calibration, an image smaller than
    one quadtree cell).

    Defined here, on the lowest floor, because the camera record (`labels.calibration`) and the crop
    rule raise it as well as the readers in `pipeline`.  The message names the offending file or
    value and the cause, on one line.
    """
