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
from pipeline.shards.parts import part_index_name  # re-exported: the labelling run's name for it
from pipeline.shard_tools.verify import verify_shard
from pipeline.labelling.fingerprints import GroupInputs, changed_frames, changed_note
from pipeline.labelling.retry import retryable

__all__ = ["LabellingError", "check_writable", "missing_dirs", "remove_if_empty", "prepare_output",
           "verified_kept", "user_path", "write_cause", "part_index_name"]

_SHARD = re.compile(r"^shard-(\d{5})\.h5$")


class LabellingError(PipelineError, RuntimeError):
    """A run that cannot start or finish (unwritable or locked output, differing config, missing
    index parts, a dead worker); the message names the file or frames and the cause.  Defined
    here, the lowest module that raises it; `pipeline.labelling.run` re-exports it."""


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
    """The cause of a write error in a few words (h5py folds errno's text into a long message, its
    strerror too: "Can't write unprocessed chunk data (file write failed: time = ...)")."""
    text = str(err)
    found = re.search(r"error message = '([^']+)'", text)
    if found:
        return found.group(1)
    if err.strerror:
        return err.strerror
    return text.splitlines()[0] if text else type(err).__name__


def _hashes(out: Path) -> Iterator[tuple[str, str | None, str | None, str | None]]:
    """(file, config_hash, manifest_hash, frames_hash) of every index and shard in `out` (None...:
    unreadable; frames_hash None in output written before it existed)."""
    for path in sorted(out.glob("index*.json")):
        try:
            index = read_index(out, path.name)
        except ShardError:
            continue
        yield path.name, index.get("config_hash"), index.get("manifest_hash"), index.get("frames_hash")
    for path in sorted(out.glob("shard-*.h5")):
        attrs = shard_status(path) or {}
        yield path.name, attrs.get("config_hash"), attrs.get("manifest_hash"), attrs.get("frames_hash")


def prepare_output(out: Path, chash: str, mhash: str, overwrite: bool, groups: list[int],
                   num_groups: int, shard_index: int, num_shards: int, frames_hash: str | None = None) -> None:
    """Refuse output of another config or manifest; with overwrite, remove all of it.

    With overwrite every shard and index of another run goes, and so do this process's own files
    and any shard beyond the new run's groups, so old shards never stay beside new ones.  Shards
    of this config that other machines of a split run wrote are kept.  Stale temporaries of this
    process's groups are removed (another machine's may be in progress).

    Output of this config whose manifest differs only in which frames failed the scan (the same
    `frames_hash`: a missing image put back) is not refused: the run goes on under the new manifest.
    Its index (and this share's part) no longer describe the output and go, and so do its shards
    beyond the new run's groups; `verified_kept` keeps the shards whose frames did not move.
    """
    mine = {shard_name(g) for g in groups}
    files = list(_hashes(out))
    same_frames = {name for name, c, m, fh in files
                   if not overwrite and c == chash and m != mhash and frames_hash is not None and fh == frames_hash}
    for name, c, m, _fh in files:
        if c is None or (c, m) == (chash, mhash) or name in same_frames:  # unreadable shards: ours are redone
            continue
        if not overwrite:
            what = "config" if c != chash else "manifest"
            raise LabellingError(f"{out / name}: written with a different {what} (hash {str(c if c != chash else m)[:12]}); "
                              "use --overwrite to replace the output, or another --out")
        (out / name).unlink(missing_ok=True)
        if name == INDEX_NAME:
            (out / "failures.csv").unlink(missing_ok=True)
    for name in same_frames:
        group = _group(name)
        if name in (INDEX_NAME, part_index_name(shard_index, num_shards)) or (group is not None and group >= num_groups):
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


def verified_kept(out: Path, groups: list[int], chash: str, mhash: str, part_name: str,
                  inputs: GroupInputs | None = None) -> tuple[list[int], list[str]]:
    """The groups whose complete shard a resume keeps, and a note per shard it relabels instead.

    A shard is kept when it is complete and carries this config and manifest hash, and, where an
    index of this run lists it, its bytes still have the index's sha256: a shard corrupted after
    it was indexed is relabelled and said so, never re-hashed into the index.  A shard no index
    lists (the run was killed before its index, or the index was deleted) is read back in full
    (`pipeline.shard_tools.verify.verify_shard`: every checksum) before it is trusted.

    With `inputs` (pipeline.labelling.fingerprints), the frames a shard recorded (`input_files`)
    must also be the group's frames now, with the same fingerprints: a shard whose frames' files
    changed is relabelled and said so; one whose frames moved (a manifest of the same frames hash
    that lists frames the earlier scan skipped) is relabelled too, one note for all of them; and
    with `inputs.retry_failed` a shard holding frames that failed is relabelled.
    """
    expected = _indexed_sha256(out, chash, mhash, part_name)
    kept, notes, moved = [], [], []
    for g in groups:
        path = out / shard_name(g)
        attrs = shard_status(path)
        want = expected.get(path.name)
        if attrs is None:
            if want is not None:
                notes.append(f"{path}: listed in the index but unreadable or incomplete; relabelling it")
            continue
        recorded = attrs.get("input_files")
        same_frames = (inputs is not None and inputs.frames_hash is not None and recorded is not None
                       and attrs.get("frames_hash") == inputs.frames_hash)
        if attrs.get("config_hash") != chash or (attrs.get("manifest_hash") != mhash and not same_frames):
            continue
        if inputs is not None:
            if inputs.retry_failed and retryable(attrs.get("failures", [])):
                continue  # retry_notes says which came back
            if recorded is not None and inputs.fingerprint is not None:
                current = inputs.current(g)
                if [fid for fid, _ in recorded] != [fid for fid, _ in current]:
                    moved.append(path.name)
                    continue
                changed = changed_frames(recorded, current)
                if changed:
                    notes.append(changed_note(path.name, changed, len(current)))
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
    if moved:
        shown = ", ".join(moved[:3]) + (f" and {len(moved) - 3} more" if len(moved) > 3 else "")
        notes.append(f"relabelling {len(moved)} shard{'s' if len(moved) > 1 else ''} whose frames moved: the "
                     f"scan lists frames it skipped before, or skips frames it listed ({shown})")
    return kept, notes
