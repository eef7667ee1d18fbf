"""StereoNet-style stereo network (Khamis et al., "StereoNet", ECCV 2018), small enough for a CPU.

left, right -> shared feature tower to 1/2**downsample -> cost volume of feature differences over
max_disparity / 2**downsample candidates -> 3D convolutions -> soft-argmin -> hierarchical
edge-aware refinement (x2 per stage, guided by the left image) back to full resolution.

Every disparity this module returns is in pixels of the full-resolution input, whatever scale the
map itself has, so the scales can be compared and upsampled without rescaling their values.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from stereonet.config import StereoNetConfig
from stereonet.warp import warp_right_to_left

__all__ = ["StereoNet", "StereoOutput", "build_model", "soft_argmin", "cost_volume", "pad_to_multiple",
           "fast_cpu_inference"]

# Images enter in [0, 1]; centring them keeps the first convolutions well conditioned.
_MEAN, _STD = 0.45, 0.25


@dataclass
class StereoOutput:
    """disparities: coarse to fine, `(B, 1, H / 2**k, W / 2**k)` float, px at full resolution;
    the last one is the full-resolution prediction.  probabilities: `(B, D, H/f, W/f)` soft-argmin
    weights of the D coarse candidates (candidate i means disparity i * f px)."""

    disparities: list[torch.Tensor]
    probabilities: torch.Tensor

    @property
    def disparity(self) -> torch.Tensor:
        return self.disparities[-1]


def _conv(cin: int, cout: int, k: int = 3, stride: int = 1, dilation: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, k, stride, padding=dilation * (k // 2), dilation=dilation, bias=False)


class _ResBlock(nn.Module):
    """conv-BN-LReLU-conv-BN plus identity (the tower's residual block)."""

    def __init__(self, ch: int, dilation: int = 1) -> None:
        super().__init__()
        self.body = nn.Sequential(
            _conv(ch, ch, dilation=dilation), nn.BatchNorm2d(ch), nn.LeakyReLU(0.2, inplace=True),
            _conv(ch, ch, dilation=dilation), nn.BatchNorm2d(ch),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.leaky_relu(x + self.body(x), 0.2)


class FeatureTower(nn.Module):
    """(B, 3, H, W) -> (B, C, H/f, W/f): `downsample` 5x5 stride-2 convs, then residual blocks."""

    def __init__(self, cfg: StereoNetConfig) -> None:
        super().__init__()
        c = cfg.feature_channels
        layers: list[nn.Module] = []
        cin = 3
        for _ in range(cfg.downsample):
            layers += [nn.Conv2d(cin, c, 5, 2, 2), nn.LeakyReLU(0.2, inplace=True)]
            cin = c
        layers += [_ResBlock(c) for _ in range(cfg.tower_blocks)]
        layers.append(nn.Conv2d(c, c, 3, 1, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def cost_volume(feat_l: torch.Tensor, feat_r: torch.Tensor, num: int) -> torch.Tensor:
    """Feature differences `(B, C, D, h, w)`: entry d at column x is f_l(x) - f_r(x - d).

    Columns x < d have no partner in the right view; they are zero, as in StereoNet.
    """
    b, c, h, w = feat_l.shape
    vol = feat_l.new_zeros(b, c, num, h, w)
    for d in range(num):
        if d == 0:
            vol[:, :, 0] = feat_l - feat_r
        elif d < w:
            vol[:, :, d, :, d:] = feat_l[..., d:] - feat_r[..., :-d]
    return vol


def soft_argmin(cost: torch.Tensor, step: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Sub-pixel disparity from a cost volume `(B, D, h, w)` (low cost = good match).

    Returns (disparity `(B, 1, h, w)` = step * sum_i i * p_i, probabilities p `(B, D, h, w)`)
    with p = softmax(-cost) over the D candidates.
    """
    prob = torch.softmax(-cost, dim=1)
    idx = torch.arange(cost.shape[1], device=cost.device, dtype=prob.dtype).view(1, -1, 1, 1)
    return (prob * idx).sum(1, keepdim=True) * step, prob


class CostFilter(nn.Module):
    """(B, C, D, h, w) feature differences -> (B, D, h, w) matching cost, by 3D convolutions."""

    def __init__(self, cfg: StereoNetConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = cfg.feature_channels
        for _ in range(cfg.cost_layers):
            layers += [
                nn.Conv3d(cin, cfg.cost_channels, 3, 1, 1, bias=False),
                nn.BatchNorm3d(cfg.cost_channels), nn.LeakyReLU(0.2, inplace=True),
            ]
            cin = cfg.cost_channels
        layers.append(nn.Conv3d(cin, 1, 3, 1, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, vol: torch.Tensor) -> torch.Tensor:
        return self.net(vol).squeeze(1)


class RefineStage(nn.Module):
    """Upsample the disparity x2, then add a residual predicted from it and the left image.

    The colour input makes the residual edge-aware: disparity edges snap to image edges.
    """

    def __init__(self, ch: int, dilations: tuple[int, ...], max_disparity: int, with_error: bool) -> None:
        super().__init__()
        self.max_disparity = float(max_disparity)
        self.with_error = with_error
        self.inp = nn.Sequential(_conv(7 if with_error else 4, ch), nn.LeakyReLU(0.2, inplace=True))
        self.blocks = nn.ModuleList(_conv(ch, ch, dilation=d) for d in dilations)
        self.out = nn.Conv2d(ch, 1, 3, 1, 1)

    def forward(self, disp: torch.Tensor, left: torch.Tensor, right: torch.Tensor, scale: int) -> torch.Tensor:
        """disp `(B, 1, h, w)` px at full resolution; left, right `(B, 3, 2h, 2w)` normalised images
        at 1/scale of full resolution -> `(B, 1, 2h, 2w)` px at full resolution."""
        up = F.interpolate(disp, size=left.shape[-2:], mode="bilinear", align_corners=False)
        inputs = [up / self.max_disparity, left]
        if self.with_error:
            warped, _ = warp_right_to_left(right, up / scale)
            inputs.append((left - warped).abs())
        x = self.inp(torch.cat(inputs, 1))
        for conv in self.blocks:
            x = F.leaky_relu(x + conv(x), 0.2)
        # The residual is predicted in units of max_disparity / 16, a scale where the last conv's
        # default initialisation starts it near zero.  No ReLU on the sum (unlike StereoNet): a
        # pixel pushed below 0 would get no gradient again and stay dead; predict() clamps instead.
        return up + self.out(x) * (self.max_disparity / 16.0)


class StereoNet(nn.Module):
    """forward(left, right): `(B, 3, H, W)` float in [0, 1], H and W multiples of 2**downsample
    -> StereoOutput.  `predict` accepts any size (pads, then crops back)."""

    def __init__(self, cfg: StereoNetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.tower = FeatureTower(cfg)
        self.filter = CostFilter(cfg)
        self.refine = nn.ModuleList(
            RefineStage(ch, cfg.refine_dilations, cfg.max_disparity, cfg.refine_with_error)
            for ch in cfg.refine_channels
        )

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> StereoOutput:
        f = self.cfg.factor
        b, _, h, w = left.shape
        assert left.shape == right.shape, f"left {tuple(left.shape)} != right {tuple(right.shape)}"
        assert h % f == 0 and w % f == 0, f"H, W = {h}, {w} must be multiples of {f}; use predict()"
        left_n = (left - _MEAN) / _STD
        right_n = (right - _MEAN) / _STD
        feats = self.tower(torch.cat([left_n, right_n], 0))  # one pass for both views
        vol = cost_volume(feats[:b], feats[b:], self.cfg.num_candidates)
        disp, prob = soft_argmin(self.filter(vol), step=float(f))
        disparities = [disp]
        for k, stage in enumerate(self.refine):
            scale = 2 ** (self.cfg.downsample - 1 - k)
            l_s = left_n if scale == 1 else F.avg_pool2d(left_n, scale)
            r_s = right_n if scale == 1 else F.avg_pool2d(right_n, scale)
            # detached: each stage learns to refine what it is given, while the matcher learns only
            # from its own losses (photometric gradients through the refinement, which only see a
            # few pixels around the estimate, kept the matcher from converging)
            disp = stage(disp.detach(), l_s, r_s, scale)
            disparities.append(disp)
        return StereoOutput(disparities, prob)

    @torch.no_grad()
    def predict(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """Any-size inference: `(B, 3, H, W)` in [0, 1] -> `(B, 1, H, W)` disparity px, >= 0."""
        h, w = left.shape[-2:]
        out = self(pad_to_multiple(left, self.cfg.factor), pad_to_multiple(right, self.cfg.factor))
        return out.disparity[..., :h, :w].clamp(min=0)


def pad_to_multiple(x: torch.Tensor, m: int) -> torch.Tensor:
    """Replicate-pad the bottom and right of `(B, C, H, W)` up to multiples of m.

    Only bottom/right: the top-left origin (and with it every disparity) stays unchanged.
    """
    h, w = x.shape[-2:]
    ph, pw = (-h) % m, (-w) % m
    return F.pad(x, (0, pw, 0, ph), mode="replicate") if ph or pw else x


def build_model(cfg: StereoNetConfig | None = None) -> StereoNet:
    """A fresh StereoNet for `cfg` (the default config when None)."""
    return StereoNet(cfg or StereoNetConfig())


def fast_cpu_inference(model: nn.Module) -> nn.Module:
    """Make an eval-mode model faster for CPU inference, in place; returns `model`.

    Each BatchNorm that follows a convolution in a Sequential is folded into that convolution's
    weight and bias (the BatchNorm becomes an Identity), and every convolution weight is stored
    channels-last (2D: NHWC, 3D: NDHWC), so oneDNN runs them channels-last: on one core 3-4x
    faster for the thin full-resolution refinement layers (8 channels at 1248x376, dilated), and a
    whole 1242x375 pass about 1.7x faster.  The function computed is the same; the values only up
    to float rounding (another summation order: about 1e-3 px of disparity at most on a KITTI
    frame).  Only for inference: the model must be in eval mode, and is no longer trainable as is.
    """
    if model.training:
        raise ValueError("fast_cpu_inference needs a model in eval mode (BatchNorm is folded with its running stats)")
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        for i in range(len(seq) - 1):
            conv, norm = seq[i], seq[i + 1]
            if isinstance(conv, (nn.Conv2d, nn.Conv3d)) and isinstance(norm, (nn.BatchNorm2d, nn.BatchNorm3d)):
                seq[i] = fuse_conv_bn_eval(conv, norm)
                seq[i + 1] = nn.Identity()
    for module in model.modules():
        if isinstance(module, (nn.Conv2d, nn.Conv3d)):
            fmt = torch.channels_last if isinstance(module, nn.Conv2d) else torch.channels_last_3d
            module.weight.data = module.weight.data.contiguous(memory_format=fmt)
    return model
