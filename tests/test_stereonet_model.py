"""The network: soft-argmin, cost volume, shapes, padding, configuration errors."""

from __future__ import annotations

import pytest
import torch

from stereonet.config import StereoNetConfig
from stereonet.errors import StereoConfigError
from stereonet.model import build_model, cost_volume, pad_to_multiple, soft_argmin

from _stereonet_helpers import small_config

SMALL = small_config()


@pytest.mark.parametrize("d0", [5.0, 7.25, 11.6])
def test_soft_argmin_recovers_a_constant_disparity(d0):
    idx = torch.arange(24, dtype=torch.float32).view(1, 24, 1, 1)
    # a quadratic cost: softmax(-cost) is a sampled Gaussian with sigma 1 around d0, whose mean is d0
    cost = 0.5 * (idx - d0) ** 2 * torch.ones(2, 24, 3, 5)
    disp, prob = soft_argmin(cost, step=8.0)
    assert disp.shape == (2, 1, 3, 5)
    assert torch.allclose(prob.sum(1), torch.ones(2, 3, 5))
    assert torch.allclose(disp, torch.full_like(disp, 8.0 * d0), atol=1e-3)
    assert torch.equal(prob.argmax(1), torch.full((2, 3, 5), round(d0)))


def test_cost_volume_matches_a_shifted_pair():
    left = torch.randn(1, 4, 3, 16)
    right = torch.cat([left[..., 3:], torch.randn(1, 4, 3, 3)], -1)  # right(x) = left(x + 3)
    # left(x) = right(x - 3): the volume vanishes at d = 3 for every column that has a partner
    vol = cost_volume(left, right, 6)
    assert torch.allclose(vol[:, :, 3, :, 3:], torch.zeros(1, 4, 3, 13))
    assert vol[:, :, 2, :, 3:].abs().sum() > 0
    assert vol.shape == (1, 4, 6, 3, 16)
    assert torch.equal(vol[:, :, 5, :, :5], torch.zeros(1, 4, 3, 5))  # columns x < d have no partner


def test_forward_shapes_and_full_resolution_units():
    model = build_model(SMALL).eval()
    left, right = torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64)
    with torch.no_grad():
        out = model(left, right)
    assert [tuple(d.shape) for d in out.disparities] == [(2, 1, 4, 8), (2, 1, 8, 16), (2, 1, 16, 32), (2, 1, 32, 64)]
    assert out.probabilities.shape == (2, 4, 4, 8)
    # soft-argmin output lies inside the candidate range, in full-resolution pixels
    assert float(out.disparities[0].min()) >= 0 and float(out.disparities[0].max()) <= 24 + 1e-4


def test_predict_any_size_pads_and_crops_back():
    model = build_model(SMALL).eval()
    left = torch.rand(1, 3, 37, 61)
    disp = model.predict(left, left)
    assert disp.shape == (1, 1, 37, 61)
    assert pad_to_multiple(left, 8).shape == (1, 3, 40, 64)
    with pytest.raises(AssertionError, match="multiples of 8"):
        model(left, left)


def test_default_model_size_is_small():
    n = sum(p.numel() for p in build_model().parameters())
    assert 1e5 < n < 1e6, n


@pytest.mark.parametrize("kw, match", [
    ({"max_disparity": 100}, "multiple of 8"),
    ({"downsample": 0}, "downsample"),
    ({"refine_channels": (8, 8)}, "refine_channels"),
    ({"cost_layers": 0}, "cost_layers"),
])
def test_config_errors_name_the_field(kw, match):
    with pytest.raises(StereoConfigError, match=match):
        StereoNetConfig(**kw)


def test_config_dict_round_trip():
    assert StereoNetConfig.from_dict(SMALL.to_dict()) == SMALL
    with pytest.raises(StereoConfigError, match="unknown"):
        StereoNetConfig.from_dict({**SMALL.to_dict(), "layers": 3})
