"""The output directory of a labelling run: what is kept on resume, what --overwrite clears, and
what a failed run leaves behind.

Files a run owns in --out: `shard-*.h5`, `index.json`, `index-I-of-M.json`, `failures.csv`, their
`.NAME.*.tmp` temporaries and the run lock (`pipeline.base.run_lock`).  Nothing else is touched.
"""

from __future__ import annotations

import contextlib
import re
import tempfile
from pathlib import Path
from typing import Iterator

from pipeline.base.errors import PipelineError
from pipeline.base.io_utils import TMP_SUFFIX, real_name, sha256_file
from pipeline.shards.store import INDEX_NAME, ShardError, read_index, shard_name, shard_status
from pipeline.shard_tools.verify import verify_shard

__all__ = ["LabellingError", "check_writable", "missing_dirs", "remove_if_empty", "prepare_output",
           "verified_kept", "user_path", "write_cause", "part_index_name"]

_SHARD = re.compile(r"^shard-(\d{5})\.h5$")


class LabellingError(PipelineError, RuntimeError):
    """A run that cannot start or finish (unwritable or locked output, differing config, missing
    index parts, a dead worker); the message names the file or frames and the cause.  Defined
    here, the lowest module that raises it; `pipeline.labelling.run` re-exports it."""


def part_index_name(shard_index: int, num_shards: int) -> str:
    return f"index-{shard_index}-of-{num_shards}.json"


def missing_dirs(out: Path) -> list[Path]:
    """`out` and those of its parents that do not exist yet, deepest first."""
    return [p for p in (out, *out.parents) if not p.exists()]


def remove_if_empty(dirs: list[Path]) -> None:
    """Remove the directories a failed run created, deepest first, as long as they are empty."""
    for path in dirs:
        with contextlib.suppress(OSError):
            path.rmdir()


def check_writable(out: Path) -> None:
    """Prove a file can be made in `out` (LabellingError otherwise); leaves no directory behind."""
    created = missing_dirs(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-test.", suffix=TMP_SUFFIX):
            pass
    except OSError as err:
        raise LabellingError(f"{out}: output directory is not writable ({err.strerror or err})") from None
    finally:
        remove_if_empty(created)


def user_path(filename: object, default: Path) -> Path:
    """The file a user knows for an OSError's file name: `.index.json.x1y2.tmp` -> `index.json`."""
    return Path(real_name(filename)) if filename else default


def write_cause(err: OSError) -> str:
    """The cause of a write error in a few words (h5py folds errno's text into a long message)."""
    if err.strerror:
        return err.strerror
    text = str(err)
    found = re.search(r"error message = '([^']+)'", text)
    return found.group(1) if found else (text.splitlines()[0] if text else type(err).__name__)


def _hashes(out: Path) -> Iterator[tuple[str, str | None, str | None]]:
    """(file, config_hash, manifest_hash) of every index and shard in `out` (None, None: unreadable)."""
    for path in sorted(out.glob("index*.json")):
        try:
            index = read_index(out, path.name)
        except ShardError:
            continue
        yield path.name, index.get("config_hash"), index.get("manifest_hash")
    for path in sorted(out.glob("shard-*.h5")):
        attrs = shard_status(path) or {}
        yield path.name, attrs.get("config_hash"), attrs.get("manifest_hash")


def prepare_output(out: Path, chash: str, mhash: str, overwrite: bool, groups: list[int],
                   num_groups: int, shard_index: int, num_shards: int) -> None:
    """Refuse output of another config or manifest; with overwrite, remove all of it.

    With overwrite every shard and index of another run goes, and so do this process's own files
    and any shard beyond the new run's groups, so old shards never stay beside new ones.  Shards
    of this config that other machines of a split run wrote are kept.  Stale temporaries of this
    process's groups are removed (another machine's may be in progress).
    """
    mine = {shard_name(g) for g in groups}
    for name, c, m in _hashes(out):
        if c is None or (c, m) == (chash, mhash):  # unreadable shards: ours are redone, see below
            continue
        if not overwrite:
            what = "config" if c != chash else "manifest"
            raise LabellingError(f"{out / name}: written with a different {what} (hash {str(c if c != chash else m)[:12]}); "
                              "use --overwrite to replace the output, or another --out")
        (out / name).unlink(missing_ok=True)
        if name == INDEX_NAME:
            (out / "failures.csv").unlink(missing_ok=True)
    if overwrite:
        stale = {p.name for p in out.glob("shard-*.h5") if (g := _group(p.name)) is not None and g >= num_groups}
        for name in [*mine, *stale, INDEX_NAME, part_index_name(shard_index, num_shards)]:
            (out / name).unlink(missing_ok=True)
    for name in mine:
        for tmp in out.glob(f".{name}.*{TMP_SUFFIX}"):
            tmp.unlink(missing_ok=True)


def _group(name: str) -> int | None:
    match = _SHARD.match(name)
    return int(match.group(1)) if match else None


def _indexed_sha256(out: Path, chash: str, mhash: str, part_name: str) -> dict[str, str]:
    """file -> sha256 of the shards listed by this run's index.json or part index (if any)."""
    found: dict[str, str] = {}
    for name in (part_name, INDEX_NAME):
        try:
            index = read_index(out, name)
        except ShardError:
            continue
        if (index.get("config_hash"), index.get("manifest_hash")) == (chash, mhash):
            found.update({s["file"]: s["sha256"] for s in index.get("shards", []) if "sha256" in s})
    return found


def verified_kept(out: Path, groups: list[int], chash: str, mhash: str, part_name: str) -> tuple[list[int], list[str]]:
    """The groups whose complete shard a resume keeps, and a note per shard it relabels instead.

    A shard is kept when it is complete and carries this config and manifest hash, and, where an
    index of this run lists it, its bytes still have the index's sha256: a shard corrupted after
    it was indexed is relabelled and said so, never re-hashed into the index.  A shard no index
    lists (the run was killed before its index, or the index was deleted) is read back in full
    (`pipeline.shard_tools.verify.verify_shard`: every checksum) before it is trusted.
    """
    expected = _indexed_sha256(out, chash, mhash, part_name)
    kept, notes = [], []
    for g in groups:
        path = out / shard_name(g)
        attrs = shard_status(path)
        want = expected.get(path.name)
        if attrs is None:
            if want is not None:
                notes.append(f"{path}: listed in the index but unreadable or incomplete; relabelling it")
            continue
        if (attrs.get("config_hash"), attrs.get("manifest_hash")) != (chash, mhash):
            continue
        if want is not None and sha256_file(path) != want:
            notes.append(f"{path}: bytes differ from the index (sha256 {want[:12]} expected); relabelling it")
            continue
        if want is None:  # no index to check it against: read it back (fletcher32, layout, trees)
            problems, _facts = verify_shard(path)
            if problems:
                first = problems[0]
                where = "/".join(x for x in (first.frame, first.dataset) if x)
                notes.append(f"{path}: not listed in an index and fails verify ({where + ': ' if where else ''}"
                             f"{first.message}); relabelling it")
                continue
        kept.append(g)
    return kept, notes
