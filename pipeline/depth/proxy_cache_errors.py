"""What a proxy cache (`pipeline.depth.proxy_cache`) that cannot be written says: one line naming the
cache's file or folder and the cause, the same whether a data worker or the training process met it.

`check_cache_folder` proves before training that the folder can be made and written (a read-only
folder, a dangling symbolic link or a file in the way stop the run at once, not in a data worker
after minutes); `cache_write_error` names a later failure (a full disk, an entry that is a folder).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from pipeline.base.errors import PipelineError
from pipeline.base.io_utils import TMP_SUFFIX, real_name

__all__ = ["ProxyCacheError", "cache_write_error", "check_cache_folder"]


class ProxyCacheError(PipelineError, OSError):
    """The proxy cache cannot be written; the message names its file or folder and the cause."""


def _cause(err: OSError, path: Path) -> str:
    if path.is_symlink() and not path.exists():
        return f"a symbolic link to {os.readlink(path)}, which does not exist"
    if isinstance(err, FileExistsError) and path.exists() and not path.is_dir():
        return "a file is in the way of the folder"
    return err.strerror or str(err)


def cache_write_error(err: OSError, path: Path) -> ProxyCacheError:
    """The ProxyCacheError for `err`, met writing the cache entry `path` (the error's own file, if it
    names one: a folder of the cache that could not be made)."""
    named = Path(real_name(err.filename)) if err.filename else path
    return ProxyCacheError(f"{named}: cannot write the SGBM proxy cache ({_cause(err, named)}); free space or "
                           "fix the folder, or pass another --proxy-cache")


def check_cache_folder(directory: Path) -> None:
    """Make `directory` (and its parents) and a file in it, then remove what this made; ProxyCacheError
    when that fails."""
    made = [p for p in (directory, *directory.parents) if not p.exists() and not p.is_symlink()]
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = None
        try:
            fd, probe = tempfile.mkstemp(dir=directory, prefix=".write-test.", suffix=TMP_SUFFIX)
            try:
                os.write(fd, b"\0")  # a full disk still makes empty files
            finally:
                os.close(fd)
        except OSError as err:
            err.filename = None  # the probe's name: the folder is what the user knows
            raise
        finally:
            if probe is not None:
                os.unlink(probe)
    except OSError as err:
        raise cache_write_error(err, directory) from None
    finally:
        for path in made:  # deepest first, only while empty
            try:
                path.rmdir()
            except OSError:
                break
