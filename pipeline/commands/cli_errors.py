"""How the two CLIs turn a user's mistake into one line, and leave every other exception a traceback.

A user can cause only errors of the packages' bases (LabelsError, StereonetError, PipelineError and,
in `qseg-train`, TrainError; docs/ARCHITECTURE.md): those become one `Error: ...` line and exit 1.
A bare ValueError, OSError or anything else is a bug and keeps its traceback.  An OSError where a
command writes a file the user named is wrapped there, by `writing(path)`, into `OutputError`.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator

import click

from labels.errors import LabelsError
from pipeline.base.errors import PipelineError
from pipeline.base.io_utils import write_error
from stereonet.errors import StereonetError

__all__ = ["PACKAGE_ERRORS", "OutputError", "user_errors", "writing", "one_line"]

# The error bases of the packages `qseg-pipeline` may import (`train` is a floor above it).
PACKAGE_ERRORS: tuple[type[Exception], ...] = (LabelsError, StereonetError, PipelineError)


class OutputError(PipelineError, OSError):
    """A file or folder the user named on the command line cannot be written (a file in the way, no
    permission, a full disk); the message names the user's path and the cause."""


@contextlib.contextmanager
def writing(path: object) -> Iterator[None]:
    """Around the writing of the user's output `path`: an OSError becomes OutputError naming the
    file (the error's own file name, else `path`) and the cause."""
    try:
        yield
    except OSError as exc:
        if isinstance(exc, PipelineError):
            raise
        raise OutputError(write_error(exc, path)) from exc


# The first line of an exception in a traceback: `module.path.ClassName: message` (any class name,
# not only ...Error: `pipeline.depth.training_data.BadFrames: ...`).
_EXCEPTION_LINE = re.compile(r"^(?:[A-Za-z_]\w*\.)*[A-Za-z_]\w*: (.*)$")


def one_line(exc: BaseException) -> str:
    """The error's message; for one re-raised from a DataLoader worker (torch puts the worker's
    whole traceback in it) only the worker's own message, without its class path, on one line."""
    text = str(exc)
    if "Original Traceback" not in text:
        return text
    lines = text.strip().splitlines()
    # The frames of a traceback are indented; the exception (its message maybe several lines) follows.
    start = 1 + max((i for i, line in enumerate(lines) if line[:1].isspace()), default=len(lines) - 2)
    head, *rest = lines[start:] or lines[-1:]
    found = _EXCEPTION_LINE.match(head)
    return " ".join([found.group(1) if found else head, *(line.strip() for line in rest)]).strip()


@contextlib.contextmanager
def user_errors(*more: type[Exception]) -> Iterator[None]:
    """Turn the package errors (PACKAGE_ERRORS, plus `more`: qseg-train adds TrainError) into one
    click error line; everything else propagates with its traceback."""
    try:
        yield
    except (*PACKAGE_ERRORS, *more) as exc:
        raise click.ClickException(one_line(exc)) from None
