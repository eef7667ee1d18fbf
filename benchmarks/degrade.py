"""Degraded copies of a stereo frame (both views alike): darkened, noisy, blurred, over-exposed.

They stand in for the frames a real drive gives every backend trouble with (a tunnel, night, rain,
low sun) while keeping the frame's GT disparity, so a depth confidence can be checked against the
real D1-all of the same backend (`benchmarks/bench_confidence.py`).  Deterministic: the noise of
each copy is seeded by its kind and level.

    copies = degraded_copies(frame)        # [(tag, StereoFrame), ...], e.g. ("dark-0.10", ...)
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from pipeline.base.frames import StereoFrame

__all__ = ["KINDS", "degrade_image", "degraded_copies"]

# kind: the levels of its copies, mildest first
KINDS = {
    "dark": (0.15, 0.05),    # grey * level, rounded: a tunnel or night frame, quantised
    "noise": (12.0, 35.0),   # additive Gaussian noise, sigma in grey levels, independent per view
    "blur": (2.0, 5.0),      # Gaussian blur, sigma px (defocus, rain on the lens)
    "over": (2.5, 5.0),      # grey * level, clipped at 255 (low sun, exposure too long)
}


def degrade_image(image: np.ndarray, kind: str, level: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8 -> the same size uint8, degraded by `kind` at `level` (see KINDS)."""
    a = image.astype(np.float32)
    if kind == "dark" or kind == "over":
        out = a * np.float32(level)
    elif kind == "noise":
        out = a + rng.normal(0.0, level, a.shape).astype(np.float32)
    elif kind == "blur":
        out = cv2.GaussianBlur(a, (0, 0), level)
    else:
        raise ValueError(f"unknown degradation {kind!r}; choose one of {sorted(KINDS)}")
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def degraded_copies(frame: StereoFrame, kinds: dict[str, tuple[float, ...]] | None = None) -> list[tuple[str, StereoFrame]]:
    """[(tag 'kind-level', degraded StereoFrame)] for every kind and level; GT and calibration unchanged."""
    out = []
    for k, (kind, levels) in enumerate((kinds or KINDS).items()):
        for j, level in enumerate(levels):
            rng = np.random.default_rng(1000 * k + j)
            left, right = (degrade_image(v, kind, level, rng) for v in (frame.left, frame.right))
            tag = f"{kind}-{level:g}"
            out.append((tag, replace(frame, frame_id=f"{frame.frame_id}_{tag}", left=left, right=right)))
    return out
