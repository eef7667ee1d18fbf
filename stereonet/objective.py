"""The training objective: self-supervised terms (plus an optional supervised one) on one batch."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

from stereonet.errors import StereoConfigError
from stereonet.warp import mirror_swap
from stereonet.losses import (
    candidate_cross_entropy, candidate_errors, cost_volume_loss, lr_consistency_loss, masked_mean,
    photometric_loss, smoothness_loss,
)
from stereonet.model import StereoNet

__all__ = ["LossConfig", "compute_loss"]


@dataclass(frozen=True)
class LossConfig:
    """Weights of the loss terms (0 switches a term off).

    photometric: reconstruction of the left view, 0.85 * (1 - SSIM) / 2 + 0.15 * L1 (`ssim_alpha`),
        averaged over every output scale upsampled to full resolution.
    smoothness: edge-aware smoothness of the mean-normalised disparity, halved per coarser scale.
    lr_consistency: |d_L - d_R warped| in px; needs the mirrored pass (which doubles the batch).
    cost_volume: expected candidate photometric error under the soft-argmin weights; it decays
        linearly to 0 at `cost_volume_until` of the training budget (it only bootstraps the matcher).
    supervised: smooth-L1 to GT disparity (px) where GT exists (`--supervision gt`).
    proxy: L1 (px) to the trusted SGBM disparities of the batch's `proxy` (`--supervision sgbm`; the
        confidence-weighted L1 of Tonioni et al. with SGBM's binary left-right confidence), every
        scale, mirrored samples included.
    candidate_ce: cross-entropy of the coarse candidate weights against the same targets (GT where
        `supervised` is on, the proxy where `proxy` is on), see losses.candidate_cross_entropy.
    """

    photometric: float = 1.0
    ssim_alpha: float = 0.85
    smoothness: float = 0.01
    lr_consistency: float = 0.01
    cost_volume: float = 0.5
    cost_volume_until: float = 0.5
    supervised: float = 0.0
    proxy: float = 0.0
    candidate_ce: float = 0.0

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if v < 0:
                raise StereoConfigError(f"loss weight {k} must be >= 0, got {v}")
        if not 0 <= self.ssim_alpha <= 1:
            raise StereoConfigError(f"ssim_alpha must be in [0, 1], got {self.ssim_alpha}")
        if not 0 < self.cost_volume_until <= 1:
            raise StereoConfigError(f"cost_volume_until must be in (0, 1], got {self.cost_volume_until}")

    def to_dict(self) -> dict:
        return asdict(self)


def _full(disp: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    return disp if disp.shape[-2:] == size else F.interpolate(disp, size=size, mode="bilinear", align_corners=False)


def compute_loss(model: StereoNet, batch: dict[str, torch.Tensor], cfg: LossConfig,
                 progress: float) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss (scalar tensor) and its weighted parts (floats) for one batch.

    batch: `left`, `right` `(B, 3, h, w)` in [0, 1], `gt` `(B, 1, h, w)` px (0 = unknown).
    progress: fraction of the training budget used, in [0, 1] (schedules the cost-volume term).
    With lr_consistency > 0 the network also sees each pair mirrored (flip(R), flip(L)), whose
    output, flipped back, is the right view's disparity.
    """
    net_cfg = getattr(model, "module", model).cfg  # the network's config, also inside a DDP wrapper
    left, right = batch["left"], batch["right"]
    b, size = left.shape[0], tuple(left.shape[-2:])
    mirrored = cfg.lr_consistency > 0
    if mirrored:
        m_left, m_right = mirror_swap(left, right)
        left, right = torch.cat([left, m_left]), torch.cat([right, m_right])
    out = model(left, right)
    n = len(out.disparities)
    parts: dict[str, torch.Tensor] = {}
    if cfg.photometric:
        photo = sum(photometric_loss(left, right, _full(d, size), cfg.ssim_alpha) for d in out.disparities)
        parts["photometric"] = cfg.photometric * photo / n
    if cfg.smoothness:
        smooth = 0.0
        for k, d in enumerate(reversed(out.disparities)):  # k = 0 is full resolution
            image = left if k == 0 else F.adaptive_avg_pool2d(left, d.shape[-2:])
            smooth = smooth + smoothness_loss(d, image) / 2**k
        parts["smoothness"] = cfg.smoothness * smooth
    if mirrored:
        d_l, d_r = out.disparity[:b], out.disparity[b:].flip(-1)
        lr = lr_consistency_loss(d_l, d_r) + lr_consistency_loss(d_r.flip(-1), d_l.flip(-1))
        parts["lr_consistency"] = cfg.lr_consistency * lr / 2
    cv_weight = cfg.cost_volume * max(0.0, 1.0 - progress / cfg.cost_volume_until)
    if cv_weight > 0:
        errors = candidate_errors(left, right, net_cfg.factor, net_cfg.num_candidates, cfg.ssim_alpha)
        parts["cost_volume"] = cv_weight * cost_volume_loss(out.probabilities.float(), errors)
    if cfg.supervised:
        gt = batch["gt"]
        sup = sum(masked_mean(F.smooth_l1_loss(_full(d[:b], size), gt, reduction="none"), gt > 0)
                  for d in out.disparities)
        parts["supervised"] = cfg.supervised * sup / n
    if cfg.proxy:
        target = batch["proxy"]
        term = sum(masked_mean((_full(d[:b], size) - target).abs(), target > 0) for d in out.disparities)
        parts["proxy"] = cfg.proxy * term / n
    targets = [batch[k] for k, on in (("gt", cfg.supervised), ("proxy", cfg.proxy)) if on]
    if cfg.candidate_ce and targets:
        prob = out.probabilities[:b].float()
        parts["candidate_ce"] = cfg.candidate_ce * sum(
            candidate_cross_entropy(prob, t, net_cfg.factor) for t in targets)
    total = sum(parts.values())
    return total, {k: float(v.detach()) for k, v in parts.items()}
