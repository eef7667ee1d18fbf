"""The stereo training run's pairs: StereoFrames from a manifest, held in memory as tensors, and random
crops / mirror-swaps of them (the swap itself is stereonet.warp.mirror_swap).

A batch is a dict of float tensors: `left`, `right` `(B, 3, h, w)` in [0, 1], `gt` `(B, 1, h, w)`
disparity px of the left view (0 = unknown; all zero for frames without GT and for mirrored samples)
and `proxy` `(B, 1, h, w)` px, the trusted SGBM disparity of the sample's left view (0 = untrusted;
all zero when the bank holds no proxies), mirrored samples included.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from pipeline.frames import StereoFrame
from stereonet.proxy import proxy_stack
from stereonet.sgbm import SgbmConfig
from stereonet.warp import mirror_swap

__all__ = ["PairBank", "select_rows", "load_frames"]


@dataclass
class PairBank:
    """Stereo pairs as uint8 tensors `(N, 3, H, W)` (all frames must share one size).

    gt: `(N, 1, H, W)` float32 px, 0 where unknown.
    proxy: `(N, 2, H, W)` float32 px, the trusted SGBM disparities of the left (0) and right (1)
    views (stereonet.proxy), 0 where untrusted; None when training without proxy targets.
    """

    left: torch.Tensor
    right: torch.Tensor
    gt: torch.Tensor
    proxy: torch.Tensor | None = None

    @classmethod
    def from_frames(cls, frames: list[StereoFrame]) -> "PairBank":
        if not frames:
            raise ValueError("no training frames")
        sizes = {f.left.shape for f in frames}
        if len(sizes) != 1:
            raise ValueError(f"training frames must share one size, got {sorted(sizes)}")
        to_t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1)  # noqa: E731
        gts = [f.gt_disparity if f.gt_disparity is not None else np.zeros(f.left.shape[:2], np.float32)
               for f in frames]
        return cls(
            torch.stack([to_t(f.left) for f in frames]),
            torch.stack([to_t(f.right) for f in frames]),
            torch.stack([torch.from_numpy(g.astype(np.float32))[None] for g in gts]),
        )

    def with_proxies(self, cfg: SgbmConfig, show_progress: bool = True) -> "PairBank":
        """The same bank with SGBM proxy targets of every pair (computed once, before training)."""
        as_np = lambda t: [np.ascontiguousarray(x.permute(1, 2, 0).numpy()) for x in t]  # noqa: E731
        stack = proxy_stack(as_np(self.left), as_np(self.right), cfg, show_progress)
        return PairBank(self.left, self.right, self.gt, torch.from_numpy(stack))

    def __len__(self) -> int:
        return self.left.shape[0]

    @property
    def size(self) -> tuple[int, int]:
        """(H, W) of every pair."""
        return int(self.left.shape[2]), int(self.left.shape[3])

    def sample(self, batch_size: int, crop: tuple[int, int], flip_prob: float,
               gen: torch.Generator) -> dict[str, torch.Tensor]:
        """A random batch: frames drawn uniformly, one random crop each (the same window in both
        views, which keeps disparities unchanged), mirror-swapped with probability flip_prob."""
        ch, cw = crop
        h, w = self.size
        assert ch <= h and cw <= w, f"crop {crop} larger than frames {(h, w)}"
        idx = torch.randint(len(self), (batch_size,), generator=gen)
        ys = torch.randint(h - ch + 1, (batch_size,), generator=gen)
        xs = torch.randint(w - cw + 1, (batch_size,), generator=gen)
        flips = torch.rand(batch_size, generator=gen) < flip_prob
        lefts, rights, gts, proxies = [], [], [], []
        for i, y, x, flip in zip(idx.tolist(), ys.tolist(), xs.tolist(), flips.tolist()):
            win = (slice(None), slice(y, y + ch), slice(x, x + cw))
            left, right, gt = self.left[i][win], self.right[i][win], self.gt[i][win]
            proxy = torch.zeros_like(gt) if self.proxy is None else self.proxy[i, :1][win]
            if flip:
                left, right = mirror_swap(left, right)
                gt = torch.zeros_like(gt)
                # the mirrored sample's left view is the flipped right view: its proxy is that view's
                proxy = torch.zeros_like(gt) if self.proxy is None else self.proxy[i, 1:][win].flip(-1)
            lefts.append(left)
            rights.append(right)
            gts.append(gt)
            proxies.append(proxy)
        return {
            "left": torch.stack(lefts).float() / 255.0,
            "right": torch.stack(rights).float() / 255.0,
            "gt": torch.stack(gts),
            "proxy": torch.stack(proxies),
        }


def select_rows(split_column: Any, split: str) -> list[int]:
    """Row indices of a manifest whose split is `split` ("all" = every row)."""
    labels = list(split_column)
    if split == "all":
        return list(range(len(labels)))
    return [i for i, s in enumerate(labels) if s == split]


def load_frames(manifest: Any, indices: list[int], show_progress: bool = True, desc: str = "load") -> list[StereoFrame]:
    """`manifest.load_frame(i)` for each index, with a progress bar (FrameError propagates)."""
    return [manifest.load_frame(i) for i in tqdm(indices, desc=desc, unit="frame", disable=not show_progress)]
