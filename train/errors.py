"""The train package's exceptions: one base, `TrainError`, that every error raised here derives from.

Each error also keeps the builtin it always was (ValueError: bad input, RuntimeError: a run that
cannot go on), so code that catches the builtin behaves as before; the CLIs catch the package bases
only.  A checkpoint error or a diverged run is `pipeline.base.errors.CheckpointError` / `TrainingDiverged`,
shared with the stereo training run.
"""

from __future__ import annotations

__all__ = ["TrainError", "TrainConfigError"]


class TrainError(Exception):
    """Base of every error the train package raises; the message names the value and the cause."""


class TrainConfigError(TrainError, ValueError):
    """A bad model or fit configuration value, key or file; the message names the key and the cause."""
