"""The index parts of a split labelling run (`labels --num-shards M --shard-index I`): their names,
which of them can exist, and the one line that names the missing ones.  Pure: no file is read here;
`qseg-pipeline index` (pipeline.labelling.run.merge_index) and `verify` both use it, so that the two
agree on what a complete split run is.

Shard group g (frames [g*K, (g+1)*K)) goes to task g % M, so a run of G groups gives every task
with I < min(M, G) at least one group; with M > G, tasks G..M-1 have nothing to label, and neither
the merge nor verify waits for their parts (such a task still writes an empty part; it is harmless).
"""

from __future__ import annotations

import re
from collections.abc import Iterable

__all__ = ["PART_PATTERN", "part_index_name", "parse_part_name", "needed_parts", "missing_parts", "missing_text",
           "idle_tasks_note"]

PART_PATTERN = "index-*-of-*.json"
_PART = re.compile(r"^index-(\d+)-of-(\d+)\.json$")
SHOWN = 3  # missing parts named in full; more are counted ("199 index parts missing, e.g. ...")


def part_index_name(shard_index: int, num_shards: int) -> str:
    """`index-I-of-M.json`: task I's part of a run split over M tasks."""
    return f"index-{shard_index}-of-{num_shards}.json"


def parse_part_name(name: str) -> tuple[int, int] | None:
    """(I, M) of a part's file name, None for any other name."""
    match = _PART.match(name)
    return (int(match.group(1)), int(match.group(2))) if match else None


def needed_parts(num_shards: int, num_groups: int) -> list[int]:
    """The task indices whose part a complete run has: those that got at least one group."""
    return list(range(min(num_shards, num_groups)))


def missing_parts(have: Iterable[int], num_shards: int, num_groups: int) -> list[str]:
    """File names of the needed parts not among the task indices `have`, in task order."""
    have = set(have)
    return [part_index_name(i, num_shards) for i in needed_parts(num_shards, num_groups) if i not in have]


def missing_text(names: list[str], shown: int = SHOWN) -> str:
    """'2 index parts missing: A, B', or past `shown` names '199 index parts missing, e.g. A, B, C, ...'."""
    count = f"{len(names)} index part{'s' if len(names) != 1 else ''} missing"
    if len(names) <= shown:
        return f"{count}: {', '.join(names)}"
    return f"{count}, e.g. {', '.join(names[:shown])}, ..."


def idle_tasks_note(num_shards: int, num_groups: int, num_frames: int, frames_per_shard: int) -> str | None:
    """One line when a split run has more tasks than shard groups (None otherwise): how many groups
    there are, which tasks get none, and the M to choose instead."""
    if num_shards <= num_groups:
        return None
    idle = f"{num_groups}..{num_shards - 1}" if num_shards - num_groups > 1 else str(num_groups)
    return (f"--num-shards {num_shards} is more than the {num_groups} shard groups of this run ({num_frames} frames, "
            f"{frames_per_shard} per shard): tasks {idle} have nothing to label and `qseg-pipeline index` does not "
            f"wait for their parts; --num-shards {num_groups} or fewer gives every task work")
