"""Frames that failed in an earlier run of an output: which were retried and which came back.

A resume keeps a shard that holds failed frames (a missing image, a read error), so those frames
stay failed however often the run is repeated; `--retry-failed` relabels such shards, and a frame
whose files changed, or that the scan skipped before and finds now, is relabelled by any resume
(`pipeline.labelling.fingerprints`).  `earlier_failures` reads what failed before the run touches
the output; `retry_notes` says, after it, which of those frames came back and which still fail,
or that some were not retried.  Frames left out for a low depth confidence are not failures to
retry (the same inputs give the same confidence).
"""

from __future__ import annotations

from pathlib import Path

from pipeline.labelling.work import LOW_CONFIDENCE
from pipeline.shards.store import INDEX_NAME, ShardError, read_index, shard_name, shard_status

__all__ = ["retryable", "earlier_failures", "retry_notes"]

_SHOWN = 8  # frame ids named in a note


def retryable(failures: list[list[str]]) -> list[str]:
    """Frame ids of a shard's `failures` rows that a retry could change (not LowConfidence)."""
    return [fid for fid, reason in failures if not str(reason).startswith(LOW_CONFIDENCE)]


def earlier_failures(out: Path, groups: list[int], chash: str, part_name: str,
                     left_to_id: dict[str, str]) -> dict[str, int | None]:
    """Frame id -> its group, of the retryable frames that failed in output `out` of this config:
    the failures of the shards of `groups`, and the frames the scan skipped (as listed by this
    share's part or index.json), by the frame id their left image now has in the manifest (by the
    path, group None, where the manifest still lacks it)."""
    found: dict[str, int | None] = {}
    for g in groups:
        attrs = shard_status(out / shard_name(g)) or {}
        if attrs.get("config_hash") == chash:
            found.update({fid: g for fid in retryable(attrs.get("failures", []))})
    for name in (part_name, INDEX_NAME):
        try:
            index = read_index(out, name)
        except ShardError:
            continue
        if index.get("config_hash") == chash:
            for path, _reason in index.get("skipped", []):
                found.setdefault(left_to_id.get(path, path), None)
    return found


def _ids(ids: list[str]) -> str:
    return ", ".join(ids[:_SHOWN]) + (f" and {len(ids) - _SHOWN} more" if len(ids) > _SHOWN else "")


def retry_notes(earlier: dict[str, int | None], written: list[int], failures: list[tuple[str, str]],
                frame_ids: list[str], k: int, retry_failed: bool) -> list[str]:
    """The run's notes about `earlier` failures: 'N of M failed frames came back: ...' for those
    whose group was labelled again (`written`), and, without retry_failed, how many stayed in kept
    shards unretried."""
    position = {fid: i for i, fid in enumerate(frame_ids)}
    again = set(written)
    failing = {str(fid) for fid, _reason in failures}
    retried = [fid for fid in earlier if fid in position and position[fid] // k in again]
    notes = []
    if retried:
        back = [fid for fid in retried if fid not in failing]
        still = [fid for fid in retried if fid in failing]
        notes.append(f"{len(back)} of {len(retried)} failed frames came back" + (f": {_ids(back)}" if back else "")
                     + (f"; still failing: {_ids(still)}" if still else ""))
    unretried = [fid for fid, g in earlier.items() if g is not None and g not in again and fid in failing]
    if unretried and not retry_failed:
        one = len(unretried) == 1
        notes.append(f"{len(unretried)} frame{'' if one else 's'} failed in an earlier run and "
                     f"{'was' if one else 'were'} not retried (--retry-failed retries {'it' if one else 'them'})")
    return notes
