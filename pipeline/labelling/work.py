"""The per-frame work of a labelling run: stereo frame + depth -> LabelledFrame, with step timings.

Runs in the worker processes: no file is written here (the main process writes the shards, in
manifest order, which keeps the output independent of the number of workers).
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from labels.config import LabelConfig
from labels.errors import FrameError
from labels.geometry import Geometry, crop_to, floor_to_cell, plan_geometry
from labels.quadtree import compile_quadtree, quadtree_cell
from labels.segment import segment_depth
from pipeline.base.frames import StereoFrame
from pipeline.shards.store import IMAGE_GZIP_LEVEL, LabelledFrame, encode_frame

__all__ = ["FrameOutcome", "FrameWork", "target_size", "frame_geometry", "LOW_CONFIDENCE", "low_confidence_reason"]

STEPS = ("read", "depth", "segment", "quadtree", "score", "encode")
LOW_CONFIDENCE = "LowConfidence"  # the failure reason's first word for a frame dropped by min_confidence


def low_confidence_reason(confidence: dict | None, min_confidence: float) -> str | None:
    """The failure reason of a frame whose depth confidence is below `min_confidence`, else None
    (also for a backend that reports no confidence)."""
    if not confidence or min_confidence <= 0 or confidence["confidence"] >= min_confidence:
        return None
    terms = ", ".join(f"{k} {v:.3f}" for k, v in confidence.get("terms", {}).items())
    return (f"{LOW_CONFIDENCE}: depth confidence {confidence['confidence']:.3f} is below min_confidence "
            f"{min_confidence:g}; not labelled" + (f" ({terms})" if terms else ""))


def target_size(sizes: list[tuple[int, int]], config: LabelConfig) -> tuple[int, int]:
    """The one output size (W, H) of a run: `config.resize`, else the crop most frames give.

    Each frame's (W, H) is floored to multiples of the top quadtree cell, 2**(L-1) px (KITTI's
    slightly different raw sizes all floor to 1216x352), and the most common result wins, ties
    going to the one met first in manifest order.  So one odd frame never shrinks the run's crop:
    a frame too small for it fails on its own (see `frame_geometry`).  When no frame holds one
    cell the answer is one cell, and every frame fails as too small.
    """
    if config.resize is not None:
        return config.resize
    cell = quadtree_cell(config.num_levels)
    floored = [floor_to_cell(w, h, config.num_levels) for w, h in sizes]
    votes = collections.Counter(s for s in floored if s[0] > 0 and s[1] > 0)
    if not votes:
        return cell, cell
    most = max(votes.values())
    return next(s for s in floored if votes.get(s) == most)


def frame_geometry(width: int, height: int, target: tuple[int, int], config: LabelConfig) -> Geometry:
    """Crop (bottom rows, centred) or resize a width x height frame to `target` (W, H).

    Raises FrameError (cropping only) when the frame is smaller than one quadtree cell or than
    the run's crop.
    """
    if config.resize is not None:
        return plan_geometry(width, height, config.num_levels, config.resize)
    cell = quadtree_cell(config.num_levels)
    if width < cell or height < cell:
        raise FrameError(f"frame {width}x{height} is smaller than one {cell}x{cell} quadtree cell")
    tw, th = target
    if width < tw or height < th:
        raise FrameError(f"frame {width}x{height} is smaller than the run's crop {tw}x{th} "
                         "(the size most frames give; use --resize to scale every frame instead)")
    return crop_to(width, height, target)


@dataclass(frozen=True)
class FrameOutcome:
    """What a worker sends back for manifest row `index`: the frame or the failure, and timings [s].

    Between the steps of a split run `frame` holds the step's product (see FrameWork.read/depth).
    scores: the depth scores of a frame with GT (pipeline.depth.scores), else None.
    confidence: the depth backend's frame confidence (DepthResult.confidence), also of a frame it
    dropped for being below the run's min_confidence.
    """

    index: int
    frame_id: str
    frame: Any
    error: str | None
    seconds: dict[str, float]
    scores: dict | None = None
    confidence: dict | None = None  # the depth's frame confidence {"confidence", "terms"}, if it has one
    inputs: str | None = None  # the frame's input fingerprint (pipeline.labelling.fingerprints), taken before the read


class FrameWork:
    """Callable per manifest row: load, depth, crop, segment, compile (built once per worker).

    load: row index -> StereoFrame; backend: StereoFrame -> DepthResult; rows: per row the
    frame_id, drive and split the shards record; errors: the exception types that mark one frame
    as failed (anything else is a bug and stops the run); scorer: (frame, depth result) -> score
    row or None (pipeline.depth.scores.DepthScorer), called for the rows marked `"score": True`;
    image_gzip: the image chunk's gzip level (None: no deflate), as the shard writer's;
    min_confidence: a frame whose depth confidence is below this is not labelled but fails with a
    reason starting LOW_CONFIDENCE (0: none is dropped); fingerprint: row index -> the fingerprint
    of the frame's input files, taken before they are read (None: none recorded).
    """

    def __init__(self, load: Callable[[int], StereoFrame], backend: Callable, rows: list[dict[str, str]],
                 config: LabelConfig, target: tuple[int, int], store_depth: bool,
                 errors: tuple[type[BaseException], ...], scorer: Callable | None = None,
                 image_gzip: int | None = IMAGE_GZIP_LEVEL, min_confidence: float = 0.0,
                 fingerprint: Callable[[int], str] | None = None) -> None:
        self.load, self.backend, self.rows = load, backend, rows
        self.config, self.target, self.store_depth, self.errors = config, target, store_depth, errors
        self.scorer, self.image_gzip, self.min_confidence = scorer, image_gzip, min_confidence
        self.fingerprint = fingerprint

    def __call__(self, index: int) -> FrameOutcome:
        """All three steps in this process (CPU backends: each worker runs its own depth)."""
        return self.finish(self.depth(self.read(index)))

    # The three steps on their own, for runs whose depth must stay in the main process (a CUDA
    # backend cannot be used in forked workers): workers read and finish, the main process depths.
    def read(self, index: int) -> FrameOutcome:
        """Load row `index`; the outcome's `frame` slot carries the StereoFrame for now."""
        seconds: dict[str, float] = {}
        inputs = self.fingerprint(index) if self.fingerprint is not None else None  # before: a change after is seen
        part = self._guard(index, seconds, lambda: self._timed(seconds, "read", self.load, index))
        return replace(part, inputs=inputs)

    def depth(self, part: FrameOutcome) -> FrameOutcome:
        """Add the depth backend's result: `frame` becomes (StereoFrame, DepthResult)."""
        if part.error is not None:
            return part
        done = self._guard(part.index, part.seconds,
                           lambda: (part.frame, self._timed(part.seconds, "depth", self.backend, part.frame)))
        return replace(done, inputs=part.inputs)

    def finish(self, part: FrameOutcome) -> FrameOutcome:
        """Crop, segment and compile: `frame` becomes the LabelledFrame."""
        if part.error is not None:
            return part
        frame, result = part.frame
        confidence = getattr(result, "confidence", None)
        low = low_confidence_reason(confidence, self.min_confidence)
        if low is not None:
            return FrameOutcome(part.index, part.frame_id, None, low, part.seconds, confidence=confidence,
                                inputs=part.inputs)
        done = self._guard(part.index, part.seconds,
                           lambda: self._label(frame, result, self.rows[part.index], part.seconds))
        if done.error is not None:
            return replace(done, confidence=confidence, inputs=part.inputs)
        encoded, scores = done.frame
        return replace(done, frame=encoded, scores=scores, confidence=confidence, inputs=part.inputs)

    def _guard(self, index: int, seconds: dict[str, float], step: Callable[[], Any]) -> FrameOutcome:
        """Run one step; an expected per-frame error becomes a failed outcome naming its cause."""
        frame_id = self.rows[index]["frame_id"]
        try:
            value = step()
        except self.errors as err:
            message = " ".join(str(err).split()) or type(err).__name__
            return FrameOutcome(index, frame_id, None, f"{type(err).__name__}: {message}", seconds)
        return FrameOutcome(index, frame_id, value, None, seconds)

    @staticmethod
    def _timed(seconds: dict[str, float], step: str, fn: Callable, *args: Any) -> Any:
        start = time.perf_counter()
        out = fn(*args)
        seconds[step] = seconds.get(step, 0.0) + time.perf_counter() - start
        return out

    def _label(self, frame: StereoFrame, result: Any, row: dict[str, str],
               seconds: dict[str, float]) -> tuple[LabelledFrame, dict | None]:
        """(the encoded LabelledFrame, the frame's depth scores or None)."""
        h0, w0 = frame.left.shape[:2]
        if result.depth.shape != (h0, w0):
            raise FrameError(f"{frame.frame_id}: depth {result.depth.shape} does not match the image {w0}x{h0}")
        try:
            geom = frame_geometry(w0, h0, self.target, self.config)
        except FrameError as err:  # name the image file where the manifest knows it
            raise FrameError(f"{row['left']}: {err}" if row.get("left") else str(err)) from None
        start = time.perf_counter()
        depth = geom.per_pixel(np.asarray(result.depth, dtype=np.float32))
        valid = geom.per_pixel(np.asarray(result.valid, dtype=bool)) & (depth > 0)
        if not valid.any():
            # An all-ignore frame teaches the network nothing and hides a broken GT map or matcher.
            raise FrameError(f"{frame.frame_id}: the depth ({getattr(self.backend, 'name', 'backend')}) has no "
                             "valid pixel in the crop; not stored as an all-ignore frame")
        calib = geom.calib(frame.calib)
        sigma = getattr(result, "uncertainty", None)  # per-pixel disparity sigma, px, if the backend has one
        sigma = None if sigma is None else geom.per_pixel(np.asarray(sigma, dtype=np.float32))
        label, road = segment_depth(depth, valid, calib, self.config, sigma)
        seconds["segment"] = time.perf_counter() - start
        levels = self._timed(seconds, "quadtree", compile_quadtree, label, self.config.num_levels)
        labelled = LabelledFrame(
            frame_id=frame.frame_id, drive=row["drive"] or frame.drive, split=row["split"],
            image=geom.image(frame.left), label=label, levels=levels, calib=calib.as_array(),
            crop=np.array(geom.crop, dtype=np.int32), orig_size=np.array([w0, h0], dtype=np.int32),
            ground_plane=road.plane, ground_surface=road.coefficients(), ground_source=road.source,
            depth=np.where(valid, depth, 0) if self.store_depth else None,
        )
        scores = None
        if self.scorer is not None and row.get("score"):  # run_labelling picks a sample of the GT frames
            scores = self._timed(seconds, "score", self.scorer, frame, result)
        # Compressing the chunks here keeps the one writing process light (see pipeline.shards.codec).
        return self._timed(seconds, "encode", encode_frame, labelled, self.store_depth, self.image_gzip), scores
