"""Self-supervised stereo losses: photometric reconstruction, smoothness, left-right consistency.

All image tensors are `(B, 3, H, W)` float in [0, 1]; disparities `(B, 1, H, W)` float in px of the
same resolution; masks `(B, 1, H, W)` bool.  Every loss returns a scalar tensor.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from stereonet.warp import sample_horizontal, warp_right_to_left

__all__ = [
    "ssim", "photometric_error", "photometric_loss", "smoothness_loss", "lr_consistency_loss",
    "candidate_errors", "cost_volume_loss", "masked_mean", "coarse_target", "candidate_cross_entropy",
]

_C1, _C2 = 0.01**2, 0.03**2  # SSIM's stabilisers for a dynamic range of 1


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM over 3x3 windows (reflection padding), `(B, C, H, W)` -> same shape, <= 1."""
    pool = lambda t: F.avg_pool2d(F.pad(t, (1, 1, 1, 1), mode="reflect"), 3, 1)  # noqa: E731
    mu_x, mu_y = pool(x), pool(y)
    var_x = pool(x * x) - mu_x**2
    var_y = pool(y * y) - mu_y**2
    cov = pool(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + _C1) * (2 * cov + _C2)
    den = (mu_x**2 + mu_y**2 + _C1) * (var_x + var_y + _C2)
    return num / den


def photometric_error(pred: torch.Tensor, target: torch.Tensor, alpha: float = 0.85) -> torch.Tensor:
    """alpha * (1 - SSIM) / 2 + (1 - alpha) * |pred - target|, averaged over channels -> `(B, 1, H, W)`."""
    dssim = ((1 - ssim(pred, target)) / 2).clamp(0, 1)
    l1 = (pred - target).abs()
    return (alpha * dssim + (1 - alpha) * l1).mean(1, keepdim=True)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of x over mask (broadcast); 0 when the mask is empty (keeps the graph, no NaN)."""
    mask = mask.expand_as(x).to(x.dtype)
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def photometric_loss(
    left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, alpha: float = 0.85
) -> torch.Tensor:
    """Photometric error of the left view rebuilt from the right through disp.

    Pixels whose match falls outside the right image (the left border, mostly) are masked out:
    the right camera never saw them, so no disparity could explain them.
    """
    warped, in_view = warp_right_to_left(right, disp)
    return masked_mean(photometric_error(warped, left, alpha), in_view)


def smoothness_loss(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware first-order smoothness: |grad d*| exp(-|grad I|), d* = d / mean(d) per image.

    Normalising by the mean makes the term independent of the disparity scale (monodepth2), so it
    cannot be lowered by shrinking all disparities.
    """
    d = disp / disp.mean((2, 3), keepdim=True).clamp(min=1e-2)  # clamp: no blow-up near d = 0
    dx = (d[..., :, 1:] - d[..., :, :-1]).abs()
    dy = (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def lr_consistency_loss(disp_left: torch.Tensor, disp_right: torch.Tensor) -> torch.Tensor:
    """Mean |d_L(x) - d_R(x - d_L(x))| in px over pixels whose match lies inside the right view."""
    d_r_at_l, in_view = sample_horizontal(disp_right, -disp_left)
    return masked_mean((disp_left - d_r_at_l).abs(), in_view)


@torch.no_grad()
def candidate_errors(left: torch.Tensor, right: torch.Tensor, factor: int, num: int,
                     alpha: float = 0.85) -> torch.Tensor:
    """Photometric error of each coarse disparity candidate, `(B, num, H/factor, W/factor)`.

    Candidate i stands for the disparities in [(i - 1/2) * factor, (i + 1/2) * factor) px.  Its error
    is the smallest photometric error over that bin, scanned in 1 px steps on images reduced by
    `factor / 2` (so 2 shifts per bin), then average-pooled over each coarse cell.  Scoring the bin,
    not only its centre, matters: on fine texture a shift 2-3 px off scores as badly as a random one.
    Where a shift's match leaves the right image, its error is the mean of the in-view shifts at
    that pixel, so out-of-view shifts are neither favoured nor penalised.
    """
    red = max(factor // 2, 1)  # image reduction
    per_bin = factor // red  # shifts per candidate bin
    l2, r2 = F.avg_pool2d(left, red), F.avg_pool2d(right, red)
    w = l2.shape[-1]
    n_shifts = num * per_bin
    b, c, h2, _ = l2.shape
    # all shifts in one batch: a few large pooling calls are far cheaper than many small ones
    shifted = r2.new_zeros(n_shifts, b, c, h2, w)
    for s in range(min(n_shifts, w)):
        shifted[s, ..., s:] = r2[..., : w - s]
    err = photometric_error(shifted.flatten(0, 1), l2.repeat(n_shifts, 1, 1, 1), alpha)
    err = err.view(n_shifts, b, h2, w).transpose(0, 1)  # (B, S, h2, w2)
    cols = torch.arange(w, device=left.device).view(1, 1, 1, w)
    in_view = cols >= torch.arange(n_shifts, device=left.device).view(1, -1, 1, 1)
    mean_in = (err * in_view).sum(1, keepdim=True) / in_view.sum(1, keepdim=True).clamp(min=1)
    err = torch.where(in_view, err, mean_in)
    # bin i covers shifts [i*per_bin - pad, (i+1)*per_bin - pad): centred on i * per_bin
    pad = per_bin // 2
    if pad:
        err = torch.cat([err[:, :1].expand(-1, pad, -1, -1), err], 1)
    binned = err[:, :n_shifts].unflatten(1, (num, per_bin)).amin(2)
    return F.avg_pool2d(binned, per_bin) if per_bin > 1 else binned


def cost_volume_loss(probabilities: torch.Tensor, errors: torch.Tensor) -> torch.Tensor:
    """Expected photometric error under the soft-argmin weights: mean over cells of sum_i p_i e_i.

    Unlike the photometric loss of the soft-argmin's output, whose gradient only sees the image
    near the current estimate, this gives every candidate a gradient, so the coarse matcher can
    jump to the right basin early in training.
    """
    assert probabilities.shape == errors.shape, f"{tuple(probabilities.shape)} != {tuple(errors.shape)}"
    return (probabilities * errors).sum(1).mean()


def coarse_target(target: torch.Tensor, factor: int, min_coverage: float = 0.25) -> tuple[torch.Tensor, torch.Tensor]:
    """A sparse full-resolution target `(B, 1, H, W)` px (0 = none) on the cost volume's grid.

    Returns (mean target of each factor x factor cell in candidate units (px / factor) `(B, 1, H/f, W/f)`,
    mask of the cells whose target covers at least `min_coverage` of their pixels).
    """
    known = (target > 0).to(target.dtype)
    cover = F.avg_pool2d(known, factor)
    mean = F.avg_pool2d(target * known, factor) / cover.clamp(min=1e-6)
    return mean / factor, cover >= min_coverage


def candidate_cross_entropy(probabilities: torch.Tensor, target: torch.Tensor, factor: int) -> torch.Tensor:
    """Cross-entropy of the soft-argmin weights `(B, D, h, w)` against a target disparity.

    target: `(B, 1, H, W)` px at full resolution, 0 = none.  Each cell's target is split between
    its two neighbouring candidates (two-hot, linear), so its expectation is the target itself.
    Why: the regression losses reach the matcher only through the soft-argmin's mean, whose
    gradient for candidate i is p_i (i - mean); while p is still flat every candidate gets almost
    the same push and the matcher crawls.  This term pulls the right candidate up directly.
    """
    cell, mask = coarse_target(target, factor)
    d = probabilities.shape[1]
    lo = cell.floor().clamp(0, d - 1)
    hi = (lo + 1).clamp(max=d - 1)
    w_hi = (cell - lo).clamp(0, 1)
    two_hot = torch.zeros_like(probabilities)
    two_hot.scatter_add_(1, lo.long(), 1 - w_hi)
    two_hot.scatter_add_(1, hi.long(), w_hi)
    ce = -(two_hot * probabilities.clamp(min=1e-8).log()).sum(1, keepdim=True)
    return masked_mean(ce, mask)
