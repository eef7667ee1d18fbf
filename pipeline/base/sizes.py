"""The one parser of WIDTHxHEIGHT texts (`--size`, `--resize`, `--crop`, benchmark size lists)."""

from __future__ import annotations

from pipeline.base.errors import SizeError

__all__ = ["parse_size", "SizeError"]


def parse_size(text: str, what: str) -> tuple[int, int]:
    """'1242x375' (or '1242X375') -> (width, height) in pixels, both > 0.

    `what` names the setting in the one-line SizeError raised for anything else (e.g. "--crop").
    """
    parts = str(text).strip().lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise SizeError(f"{what} {text!r}: expected WIDTHxHEIGHT (two positive integers), e.g. 1242x375")
    return int(parts[0]), int(parts[1])
