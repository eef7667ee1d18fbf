"""The pipeline package's exceptions: one base, `PipelineError`, and the errors both trainers share.

Every error raised in `pipeline` derives from `PipelineError`.  Each also keeps the builtin it always
was (ValueError: bad input, RuntimeError: a run that cannot go on), so code that catches the builtin
behaves as before; the CLIs catch the four package bases only (docs/ARCHITECTURE.md).

`CheckpointError` and `TrainingDiverged` live here, not in `stereonet` or `train`, because both the
stereo training run (`pipeline`) and `qseg-train` (`train`, a floor above) raise them.
"""

from __future__ import annotations

from stereonet.errors import BackendError

__all__ = ["PipelineError", "CheckpointError", "StereoCheckpointError", "TrainingDiverged", "SizeError",
           "ConfigFileError"]


class PipelineError(Exception):
    """Base of every error the pipeline package raises; the message names the value and the cause."""


class CheckpointError(PipelineError, ValueError):
    """A checkpoint (stereonet or quadtree network) is missing, truncated or corrupt, is another
    program's file, or holds another architecture.  The message names the file and the cause."""


class TrainingDiverged(PipelineError, RuntimeError):
    """A training run's loss became non-finite; the message says at which step and which checkpoint
    is kept."""


class SizeError(PipelineError, ValueError):
    """A WIDTHxHEIGHT text that is not two positive integers (pipeline.base.sizes.parse_size)."""


class ConfigFileError(PipelineError, ValueError):
    """A bad `--config FILE.toml`, `--set section.key=value` or config key; the message names the
    key (or the file) and the cause."""


class StereoCheckpointError(CheckpointError, BackendError):
    """A stereonet checkpoint that cannot be used: a CheckpointError, and also the BackendError of the
    `stereonet` / `fused` depth backend that tried to load it (so `labels --depth stereonet` reports it
    as the backend's failure, as it always did)."""
