"""Horizontal warping of rectified views through a disparity map (differentiable, bilinear).

Convention: a left-view pixel (x, y) with disparity d >= 0 sees the same scene point as the right
view at (x - d, y).  So the left view is reconstructed by sampling the right image at x - d, and the
right view by sampling the left image at x + d with the right view's disparity.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["sample_horizontal", "warp_right_to_left", "warp_left_to_right", "mirror_swap"]


def sample_horizontal(src: torch.Tensor, offset: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample `src (B, C, H, W)` at (x + offset, y), bilinear in x.

    offset: `(B, 1, H, W)` px.  Returns (sampled `(B, C, H, W)`, in_view `(B, 1, H, W)` bool: the
    sample position lies inside [0, W - 1], i.e. the other camera saw that point at all).
    """
    b, _, h, w = src.shape
    assert offset.shape == (b, 1, h, w), f"offset {tuple(offset.shape)} != {(b, 1, h, w)}"
    xs = torch.arange(w, device=src.device, dtype=offset.dtype).view(1, 1, 1, w) + offset
    ys = torch.arange(h, device=src.device, dtype=offset.dtype).view(1, 1, h, 1).expand(b, 1, h, w)
    # align_corners=True maps -1 / +1 onto the centres of the first / last pixel, so the
    # normalisation below is exact in pixel units.
    gx = 2.0 * xs / max(w - 1, 1) - 1.0
    gy = 2.0 * ys / max(h - 1, 1) - 1.0
    grid = torch.cat([gx, gy], 1).permute(0, 2, 3, 1)
    out = F.grid_sample(src, grid.to(src.dtype), mode="bilinear", padding_mode="border", align_corners=True)
    in_view = (xs >= 0) & (xs <= w - 1)
    return out, in_view


def warp_right_to_left(right: torch.Tensor, disp_left: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Reconstruct the left view: right image sampled at x - d_left.  Shapes as `sample_horizontal`."""
    return sample_horizontal(right, -disp_left)


def warp_left_to_right(left: torch.Tensor, disp_right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Reconstruct the right view: left image sampled at x + d_right."""
    return sample_horizontal(left, disp_right)


def mirror_swap(left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mirrored pair: (flip(right), flip(left)) along W.

    Mirroring a rectified pair turns the right view into a valid left view with positive disparity,
    so this is the only horizontal flip that keeps the stereo geometry.  Its disparity is the
    mirrored disparity of the *right* view, which is why GT is dropped for mirrored samples.
    """
    return right.flip(-1), left.flip(-1)
