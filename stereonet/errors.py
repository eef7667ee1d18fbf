"""The stereonet package's exceptions: one base, `StereonetError`, that every error raised here derives from.

Each error also keeps the builtin it always was (ValueError: bad input, RuntimeError: a backend that
cannot run), so code that catches the builtin behaves as before; the CLIs catch the package bases only.
"""

from __future__ import annotations

__all__ = ["StereonetError", "StereoConfigError", "BackendError"]


class StereonetError(Exception):
    """Base of every error the stereonet package raises; the message names the value and the cause."""


class StereoConfigError(StereonetError, ValueError):
    """A stereo configuration value is out of range; the message names the field and the value."""


class BackendError(StereonetError, RuntimeError):
    """A depth backend cannot produce depth for this input (e.g. `gt` on a frame without GT,
    a bad setting, or an unusable checkpoint).  The message names the frame, file or value."""
