"""The stereo training run's samples, streamed: each step's batch is drawn from frames read from disk
when they are sampled, never from the whole split held in memory.

- A *source* lists the training frames and loads one on demand: `ManifestSource` (rows of a
  manifest: what `stereonet train` uses; frames of any size) or `FrameListSource` (frames already
  in memory: tests and small experiments).
- `draw_batch` makes one batch: frames drawn uniformly, one random crop each (the same window in
  both views, which keeps disparities unchanged), mirror-swapped with probability `flip_prob`.
- `StereoBatches` is that as a `torch.utils.data.Dataset` indexed by the step, for a DataLoader with
  worker processes.  The draws of step s come from a generator seeded by (seed, s, rank) alone, so
  the batches do not depend on the number of workers, a resumed run draws exactly the batches of an
  uninterrupted one, and each rank of a torchrun job draws its own.

A batch is a dict: float tensors `left`, `right` `(B, 3, h, w)` in [0, 1], `gt` `(B, 1, h, w)`
disparity px of the left view (0 = unknown; all zero for frames without GT and for mirrored samples),
`proxy` `(B, 1, h, w)` px, the trusted SGBM disparity of the sample's left view (0 = untrusted; all
zero without a proxy cache), mirrored samples included; and `skipped`, a list of
`(frame, reason)` for frames that could not be read and were replaced by another draw.

In a DataLoader worker (`carry_errors`) a package error (a proxy cache that cannot be written, a
batch that cannot be filled) is not raised there, where torch would fold the worker's traceback into
the message and lose its type: the item is `{"error": exception}` instead, and `raise_carried`
raises it in the training process, so the user reads the line --workers 0 gives.
"""

from __future__ import annotations

import pickle
from typing import Any, Protocol, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from labels.errors import FrameError, LabelsError
from pipeline.base.errors import PipelineError
from pipeline.base.frames import StereoFrame
from pipeline.depth.proxy_cache import ProxyCache
from stereonet.errors import StereonetError
from stereonet.warp import mirror_swap

__all__ = ["FrameSource", "ManifestSource", "FrameListSource", "StereoBatches", "draw_batch", "step_generator",
           "select_rows", "BadFrames", "MAX_REDRAWS", "raise_carried"]

MAX_REDRAWS = 32  # unreadable frames one batch slot may skip before the batch gives up
CARRIED = (PipelineError, LabelsError, StereonetError)  # a user's or the environment's fault: one line


class BadFrames(PipelineError, RuntimeError):
    """A batch could not be filled: every draw of a slot hit an unreadable frame."""


class FrameSource(Protocol):
    def __len__(self) -> int: ...
    def load(self, i: int) -> StereoFrame: ...
    def name(self, i: int) -> str: ...
    def sizes(self) -> list[tuple[int, int]]: ...
    def gt_count(self) -> int: ...


class ManifestSource:
    """Rows `rows` of a manifest; frame i is decoded (images, calibration, GT) only when sampled.
    Frame sizes and GT presence come from the manifest's own columns, so nothing is read up front."""

    def __init__(self, manifest: Any, rows: Sequence[int]) -> None:
        if not rows:
            raise ValueError("no training frames")
        self.manifest = manifest
        self.rows = list(rows)

    def __len__(self) -> int:
        return len(self.rows)

    def load(self, i: int) -> StereoFrame:
        return self.manifest.load_frame(self.rows[i])

    def name(self, i: int) -> str:
        return str(self.manifest.rows["frame_id"].iat[self.rows[i]])

    def sizes(self) -> list[tuple[int, int]]:
        table = self.manifest.rows.iloc[self.rows]
        return sorted({(int(h), int(w)) for h, w in zip(table["height"], table["width"])})

    def gt_count(self) -> int:
        return int(self.manifest.rows["has_gt"].iloc[self.rows].astype(bool).sum())


class FrameListSource:
    """Frames already in memory (of any sizes)."""

    def __init__(self, frames: Sequence[StereoFrame]) -> None:
        if not frames:
            raise ValueError("no training frames")
        self.frames = list(frames)

    def __len__(self) -> int:
        return len(self.frames)

    def load(self, i: int) -> StereoFrame:
        return self.frames[i]

    def name(self, i: int) -> str:
        return self.frames[i].frame_id

    def sizes(self) -> list[tuple[int, int]]:
        return sorted({f.left.shape[:2] for f in self.frames})

    def gt_count(self) -> int:
        return sum(f.gt_disparity is not None for f in self.frames)


def step_generator(seed: int, step: int, rank: int = 0) -> torch.Generator:
    """The generator of every random draw of step `step` on rank `rank`: a function of the three alone."""
    state = np.random.SeedSequence([seed, step, rank]).generate_state(2, dtype=np.uint32)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def _chw(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1)


def _sample(frame: StereoFrame, proxies: ProxyCache | None, crop: tuple[int, int], flip_prob: float,
            gen: torch.Generator) -> tuple[torch.Tensor, ...]:
    """One crop of one frame -> (left, right uint8 (3, h, w), gt, proxy float32 (1, h, w))."""
    ch, cw = crop
    h, w = frame.left.shape[:2]
    if ch > h or cw > w:
        raise FrameError(f"{frame.frame_id}: {w}x{h} is smaller than the crop {cw}x{ch}")
    y = int(torch.randint(h - ch + 1, (1,), generator=gen))
    x = int(torch.randint(w - cw + 1, (1,), generator=gen))
    flip = bool(torch.rand(1, generator=gen) < flip_prob)
    win = (slice(None), slice(y, y + ch), slice(x, x + cw))
    left, right = _chw(frame.left)[win], _chw(frame.right)[win]
    zero = torch.zeros((1, ch, cw), dtype=torch.float32)
    gt = zero if frame.gt_disparity is None else torch.from_numpy(frame.gt_disparity.astype(np.float32))[None][win]
    both = None if proxies is None else torch.from_numpy(proxies.get(frame.left, frame.right))
    proxy = zero if both is None else both[:1][win]
    if flip:
        left, right = mirror_swap(left, right)
        gt = zero
        # the mirrored sample's left view is the flipped right view: its proxy is that view's
        proxy = zero if both is None else both[1:][win].flip(-1)
    return left, right, gt, proxy


def draw_batch(source: FrameSource, batch_size: int, crop: tuple[int, int], flip_prob: float,
               gen: torch.Generator, proxies: ProxyCache | None = None) -> dict[str, Any]:
    """A random batch of `batch_size` crops (see the module docstring for its keys).

    A frame that cannot be read (FrameError) is recorded in `skipped` and its slot drawn again, at
    most MAX_REDRAWS times (then BadFrames)."""
    parts: list[tuple[torch.Tensor, ...]] = []
    skipped: list[tuple[str, str]] = []
    for _ in range(batch_size):
        for _attempt in range(MAX_REDRAWS):
            i = int(torch.randint(len(source), (1,), generator=gen))
            try:
                parts.append(_sample(source.load(i), proxies, crop, flip_prob, gen))
                break
            except FrameError as err:
                skipped.append((source.name(i), str(err)))
        else:
            raise BadFrames(f"{MAX_REDRAWS} draws in a row hit unreadable frames; last: {skipped[-1][1]}")
    left, right, gt, proxy = (torch.stack(t) for t in zip(*parts))
    return {"left": left.float() / 255.0, "right": right.float() / 255.0, "gt": gt, "proxy": proxy,
            "skipped": skipped}


class StereoBatches(Dataset):
    """Item s = the batch of step s (on `rank`), drawn by `draw_batch` with `step_generator(seed, s, rank)`."""

    def __init__(self, source: FrameSource, batch_size: int, crop: tuple[int, int], flip_prob: float,
                 seed: int, rank: int = 0, proxies: ProxyCache | None = None, carry_errors: bool = False) -> None:
        self.source, self.batch_size, self.crop, self.flip_prob = source, batch_size, crop, flip_prob
        self.seed, self.rank, self.proxies, self.carry_errors = seed, rank, proxies, carry_errors

    def __len__(self) -> int:
        return 2**62  # indexed by the step; the sampler decides which steps are drawn

    def __getitem__(self, step: int) -> dict[str, Any]:
        gen = step_generator(self.seed, step, self.rank)
        if not self.carry_errors:
            return draw_batch(self.source, self.batch_size, self.crop, self.flip_prob, gen, self.proxies)
        try:
            return draw_batch(self.source, self.batch_size, self.crop, self.flip_prob, gen, self.proxies)
        except CARRIED as exc:
            return {"error": _picklable(exc)}


def _picklable(exc: BaseException) -> BaseException:
    """`exc` if it survives the trip to the training process, else a BadFrames with its message."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001  (any pickling failure: the message still goes)
        return BadFrames(str(exc))


def raise_carried(batch: dict[str, Any]) -> None:
    """Raise the error a data worker carried in `batch` (see StereoBatches), if any."""
    error = batch.pop("error", None)
    if error is not None:
        raise error


def select_rows(split_column: Any, split: str) -> list[int]:
    """Row indices of a manifest whose split is `split` ("all" = every row)."""
    labels = list(split_column)
    if split == "all":
        return list(range(len(labels)))
    return [i for i, s in enumerate(labels) if s == split]
