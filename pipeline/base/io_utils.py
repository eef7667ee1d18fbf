"""Small I/O helpers every stage uses: atomic writes, hashing, canonical JSON.

Nothing that was already good is lost: files are written under a temporary name in the same
directory and renamed into place with `os.replace`, which is atomic on POSIX file systems.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterator

__all__ = ["atomic_path", "atomic_write_text", "sha256_file", "canonical_json", "config_hash", "first_sentence",
           "write_error", "real_name", "json_safe", "TMP_SUFFIX"]

TMP_SUFFIX = ".tmp"
NAME_MAX = 255  # bytes of one file name (Linux, macOS)
_MKSTEMP_CHARS = 8  # tempfile's random part
_FULL = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)  # a write that found no room (the error names no file)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it onto `path`, on error delete it.

    Example: `with atomic_path("out.h5") as tmp: write(tmp)`.  Temporary names end in `.tmp`
    (and start with a dot) so that a killed run leaves nothing that looks complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp: Path | None = None
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=tmp_prefix(path.name), suffix=TMP_SUFFIX, dir=path.parent)
        os.close(fd)
        tmp = Path(tmp_name)
        yield tmp
        # mkstemp makes the file 0600; give the result the mode any newly created file would get.
        os.chmod(tmp, 0o666 & ~_current_umask())
        os.replace(tmp, path)
    except OSError as err:
        _name_real_path(err, tmp, path)
        raise
    finally:
        if tmp is not None and tmp.exists():
            tmp.unlink()


def _name_real_path(err: OSError, tmp: Path | None, path: Path) -> None:
    """Make an error about the hidden temporary file name the file the user asked for.

    The temp name (`.m.csv.n9x0nn83.tmp`) means nothing to the user and is gone once we clean up;
    mkstemp's own errors name a temp file too.  The error object is edited in place so that its
    type, errno and traceback stay as they were.
    """
    def hidden(name: object) -> bool:
        base = Path(str(name)).name
        return str(name) == str(tmp) or (base.startswith(tmp_prefix(path.name)) and base.endswith(TMP_SUFFIX))

    if err.filename is not None and hidden(err.filename):
        err.filename = str(path)
    if err.filename is None and tmp is not None and err.errno in _FULL:  # a write into the temp file
        err.filename = str(path)
    if err.filename2 is not None and hidden(err.filename2):  # os.replace(tmp, path) names both
        err.filename2 = None
    if tmp is not None and err.strerror and str(tmp) in err.strerror:
        err.strerror = err.strerror.replace(str(tmp), str(path))
    if tmp is not None and err.strerror is None and len(err.args) == 1 and str(tmp) in str(err.args[0]):
        err.args = (str(err.args[0]).replace(str(tmp), str(path)),)  # h5py puts the name in its message


def tmp_prefix(name: str) -> str:
    """The start of atomic_path's temporary names for file `name`: `.NAME.`, with NAME cut so that the
    whole temporary name (prefix, mkstemp's 8 characters, `.tmp`) fits NAME_MAX (255 bytes): any name
    that fits can be written.  (A cut name no longer gives the file's name back: `real_name`.)"""
    room = NAME_MAX - 2 - _MKSTEMP_CHARS - len(TMP_SUFFIX)
    raw = os.fsencode(name)
    if len(raw) > room:
        name = raw[:room].decode("utf-8", "ignore") if _utf8() else os.fsdecode(raw[:room])
    return f".{name}."


def _utf8() -> bool:
    return sys.getfilesystemencoding().lower().replace("-", "") == "utf8"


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
    name = real_name(err.filename) if err.filename is not None else path
    return f"{name}: cannot write ({err.strerror or err})"


def real_name(name: object) -> str:
    """The user's path behind one of atomic_path's temporary names (`d/.m.csv.n9x0nn83.tmp` -> `d/m.csv`)."""
    p = Path(str(name))
    parts = p.name.split(".")
    if p.name.startswith(".") and p.name.endswith(TMP_SUFFIX) and len(parts) >= 4:
        return str(p.with_name(".".join(parts[1:-2])))
    return str(name)


def json_safe(obj: Any) -> Any:
    """`obj` with every non-finite float (nan, inf) replaced by None, recursively (dicts, lists, tuples).

    Python's json writes bare `NaN`/`Infinity`, which strict JSON readers refuse; dump the result
    with `allow_nan=False` so that anything missed fails here instead of in the reader.
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj
