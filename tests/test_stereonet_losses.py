"""Warping, SSIM and the self-supervised loss terms against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stereonet.losses import (
    candidate_errors, cost_volume_loss, lr_consistency_loss, photometric_error, photometric_loss,
    smoothness_loss, ssim,
)
from stereonet.warp import sample_horizontal, warp_right_to_left

from _stereonet_helpers import texture

C1, C2 = 0.01**2, 0.03**2


def _ramp(h: int = 4, w: int = 10) -> torch.Tensor:
    """(1, 1, h, w) with value x in column x."""
    return torch.arange(w, dtype=torch.float32).view(1, 1, 1, w).expand(1, 1, h, w).clone()


def test_warp_integer_shift_reads_x_minus_d():
    right = _ramp()
    warped, in_view = warp_right_to_left(right, torch.full((1, 1, 4, 10), 3.0))
    # left pixel x sees the right image at x - 3
    assert torch.allclose(warped[..., 3:], right[..., :7])
    assert not in_view[..., :3].any() and in_view[..., 3:].all()


def test_warp_half_pixel_is_linear_interpolation():
    warped, in_view = warp_right_to_left(_ramp() ** 2, torch.full((1, 1, 4, 10), 0.5))
    # between columns x-1 and x of x**2: ((x-1)**2 + x**2) / 2
    x = torch.arange(1, 10, dtype=torch.float32)
    assert torch.allclose(warped[0, 0, 0, 1:], ((x - 1) ** 2 + x**2) / 2)
    assert not in_view[..., 0].any()


def test_sample_horizontal_shape_check():
    with pytest.raises(AssertionError, match="offset"):
        sample_horizontal(torch.zeros(1, 3, 4, 5), torch.zeros(1, 1, 4, 6))


def test_ssim_identical_images_is_one():
    x = torch.from_numpy(texture(16, 16, np.random.default_rng(0))).permute(2, 0, 1)[None]
    assert torch.allclose(ssim(x, x), torch.ones_like(x), atol=1e-5)


def test_ssim_and_photometric_error_of_constant_images():
    a, b = 0.5, 0.3
    x, y = torch.full((1, 3, 5, 5), a), torch.full((1, 3, 5, 5), b)
    expected = (2 * a * b + C1) / (a * a + b * b + C1)  # the variance terms cancel (C2 / C2)
    assert torch.allclose(ssim(x, y), torch.full_like(x, expected), atol=1e-5)
    err = photometric_error(x, y)
    assert err.shape == (1, 1, 5, 5)
    assert torch.allclose(err, torch.full_like(err, 0.85 * (1 - expected) / 2 + 0.15 * (a - b)), atol=1e-5)


def test_photometric_loss_is_lowest_at_the_true_disparity():
    rng = np.random.default_rng(1)
    tex = torch.from_numpy(texture(24, 60, rng)).permute(2, 0, 1)[None]
    left, right = tex[..., :40], tex[..., 6:46]  # left(x) = right(x - 6): disparity 6
    losses = {d: float(photometric_loss(left, right, torch.full((1, 1, 24, 40), float(d)))) for d in range(0, 12)}
    assert min(losses, key=losses.get) == 6
    # not 0: the 3x3 SSIM windows of the first in-view column reach into the masked border
    assert losses[6] < 0.1 * min(v for d, v in losses.items() if d != 6)


def test_smoothness_edge_aware():
    flat = torch.full((1, 1, 8, 8), 5.0)
    image = torch.zeros(1, 3, 8, 8)
    assert float(smoothness_loss(flat, image)) == 0.0
    step = flat.clone()
    step[..., 4:] = 10.0
    edge = image.clone()
    edge[..., 4:] = 1.0
    assert float(smoothness_loss(step, edge)) < float(smoothness_loss(step, image))


def test_lr_consistency_hand_cases():
    d = torch.full((1, 1, 4, 20), 3.0)
    assert float(lr_consistency_loss(d, d)) == pytest.approx(0.0)
    assert float(lr_consistency_loss(d, d + 2)) == pytest.approx(2.0)


def test_candidate_errors_pick_the_right_bin():
    rng = np.random.default_rng(2)
    tex = torch.from_numpy(texture(32, 120, rng, blur=2.0)).permute(2, 0, 1)[None]
    left, right = tex[..., :96], tex[..., 16:112]  # disparity 16 px = candidate 2 at factor 8
    err = candidate_errors(left, right, factor=8, num=6)
    assert err.shape == (1, 6, 4, 12)
    wta = err.argmin(1)[..., 3:]  # cells right of the 24 px where large shifts leave the image
    assert (wta == 2).float().mean() > 0.9


def test_cost_volume_loss_one_hot_equals_chosen_error():
    err = torch.rand(2, 5, 3, 4)
    best = err.argmin(1, keepdim=True)
    one_hot = torch.zeros_like(err).scatter_(1, best, 1.0)
    assert float(cost_volume_loss(one_hot, err)) == pytest.approx(float(err.min(1).values.mean()), rel=1e-6)
    assert float(cost_volume_loss(torch.full_like(err, 0.2), err)) >= float(cost_volume_loss(one_hot, err))


def test_candidate_cross_entropy_is_lowest_at_the_two_hot_target():
    from stereonet.losses import candidate_cross_entropy, coarse_target

    target = torch.zeros(1, 1, 16, 16)
    target[..., :8, :] = 20.0  # top half: 20 px = candidate 2.5 at factor 8; bottom: no target
    cell, mask = coarse_target(target, 8)
    assert torch.allclose(cell[mask], torch.tensor(2.5)) and mask.tolist() == [[[[True, True], [False, False]]]]
    two_hot = torch.zeros(1, 6, 2, 2)
    two_hot[:, 2], two_hot[:, 3] = 0.5, 0.5
    flat = torch.full((1, 6, 2, 2), 1 / 6)
    peaked = torch.zeros(1, 6, 2, 2)
    peaked[:, 4] = 1.0
    ce = lambda p: float(candidate_cross_entropy(p, target, 8))  # noqa: E731
    assert ce(two_hot) < ce(flat) < ce(peaked.clamp(min=1e-8))
    assert ce(two_hot) == pytest.approx(float(torch.log(torch.tensor(2.0))), rel=1e-4)
