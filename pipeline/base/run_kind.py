"""Which program's run an output folder holds, from the files each writes, so that a command given
another program's --out says what is there ("holds a qseg-train fit run") instead of misnaming it
or reading the other's `last.pt` as its own.

    stereonet training run   qseg-pipeline stereonet train: stereonet.pt, loss.csv (and last.pt)
    qseg-train fit run       qseg-train fit: best.pt, train.csv, val.csv, summary.json, config.json (and last.pt)
    labelling run            qseg-pipeline labels: index.json, index-I-of-M.json, shard-NNNNN.h5
"""

from __future__ import annotations

import os
from pathlib import Path

from pipeline.base.errors import PipelineError

__all__ = ["RUN_KINDS", "run_kinds", "refuse_other_runs", "OtherRunError"]

RUN_KINDS: dict[str, tuple[str, ...]] = {
    "stereonet training run": ("stereonet.pt", "loss.csv"),
    "qseg-train fit run": ("best.pt", "train.csv", "val.csv", "summary.json", "config.json"),
    "labelling run": ("index.json", "index-*-of-*.json", "shard-[0-9][0-9][0-9][0-9][0-9].h5"),
}


class OtherRunError(PipelineError, ValueError):
    """The output folder holds another program's run; the message names it and its files."""


def run_kinds(folder: str | os.PathLike) -> dict[str, list[str]]:
    """{kind: the files of that kind found in `folder`} for every kind with at least one."""
    folder = Path(folder)
    if not folder.is_dir():
        return {}
    found = {}
    for kind, patterns in RUN_KINDS.items():
        names = sorted({p.name for pattern in patterns for p in folder.glob(pattern) if p.is_file()})
        if names:
            found[kind] = names
    return found


def refuse_other_runs(folder: str | os.PathLike, mine: str, error: type[Exception] = OtherRunError) -> None:
    """Raise `error` naming the first run in `folder` of a kind other than `mine` (a RUN_KINDS key)."""
    for kind, names in run_kinds(folder).items():
        if kind != mine:
            shown = ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
            raise error(f"{folder}: holds a {kind} ({shown}), not a {mine}; choose another --out")
