"""The stereonet stage's exceptions (a module of their own so that every other module can raise them)."""

from __future__ import annotations

__all__ = ["BackendError", "CheckpointError"]


class BackendError(RuntimeError):
    """A depth backend cannot produce depth for this input (e.g. `gt` on a frame without GT,
    a bad setting, or an unusable checkpoint).  The message names the frame, file or value."""


class CheckpointError(BackendError):
    """A stereonet checkpoint is missing, truncated or corrupt, or holds another architecture."""
