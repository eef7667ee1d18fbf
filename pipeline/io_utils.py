"""Small I/O helpers every stage uses: atomic writes, hashing, canonical JSON.

Nothing that was already good is lost: files are written under a temporary name in the same
directory and renamed into place with `os.replace`, which is atomic on POSIX file systems.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator

__all__ = ["atomic_path", "atomic_write_text", "sha256_file", "canonical_json", "config_hash", "first_sentence",
           "write_error", "TMP_SUFFIX"]

TMP_SUFFIX = ".tmp"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it onto `path`, on error delete it.

    Example: `with atomic_path("out.h5") as tmp: write(tmp)`.  Temporary names end in `.tmp`
    (and start with a dot) so that a killed run leaves nothing that looks complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp makes the file 0600; give the result the mode any newly created file would get.
        os.chmod(tmp, 0o666 & ~_current_umask())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: equal configs give equal strings (and hashes)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def config_hash(obj: Any) -> str:
    """sha256 hex digest of `canonical_json(obj)`."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()


def first_sentence(exc: BaseException) -> str:
    """The first sentence of an exception's message (its type name if it has none).

    Library errors such as torch.load's run to a paragraph of advice; a one-line error for the
    user keeps what is wrong and drops the rest.
    """
    text = str(exc).strip()
    return text.splitlines()[0].split(". ")[0] if text else type(exc).__name__


def write_error(err: OSError, path: object = "?") -> str:
    """One line naming the output path and the cause, e.g. 'out/x.png: cannot write (Not a directory)'.

    `path` names the output when the error carries no file name of its own.
    """
    return f"{err.filename or path}: cannot write ({err.strerror or err})"
