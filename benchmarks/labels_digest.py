"""Which labels code a benchmark measured: the sha256 (first 12 hex digits) of every module of labels/,
recorded in the benchmarks' JSON (the road model changes while it is tuned; a number is only comparable
with numbers of the same digest).

    from labels_digest import labels_digest
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import labels

__all__ = ["labels_digest"]


def labels_digest() -> dict[str, str]:
    """{"all": sha256[:12] over every module of the imported `labels` package (names and bytes, sorted),
    then each file's}."""
    files = sorted(Path(labels.__file__).resolve().parent.glob("*.py"))
    each = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()[:12] for p in files}
    whole = hashlib.sha256("".join(f"{k} {v}\n" for k, v in each.items()).encode()).hexdigest()[:12]
    return {"all": whole, **each}
