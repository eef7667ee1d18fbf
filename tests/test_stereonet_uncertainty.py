"""The network's disparity sigma: left-right inconsistency, the quantile fit, the fused backend's map."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.depth.backends import FusedBackend, make_backend
from pipeline.depth.checkpoint import save_checkpoint
from stereonet.errors import BackendError
from stereonet.model import build_model
from stereonet.uncertainty import (UncertaintyConfig, disparity_sigma, edge_spread, fit_sigma_model,
                                   frame_sigma_model, lr_inconsistency)

from _stereonet_helpers import make_frame, small_config


def test_lr_inconsistency_of_a_consistent_pair_is_zero_and_off_image_is_inf():
    left = np.full((2, 10), 3.0, np.float32)
    right = np.full((2, 10), 3.0, np.float32)
    right[0, 5] = 7.0  # the match of left pixel 8 (8 - 3 = 5) disagrees by 4 px
    lr = lr_inconsistency(left, right)
    assert np.isinf(lr[:, :3]).all()  # x - d < 0: the right camera never saw these
    assert lr[0, 8] == pytest.approx(4.0)
    assert lr[1, 3:].max() == 0 and lr[0, 3:8].max() == 0
    with pytest.raises(BackendError, match="disparities"):
        lr_inconsistency(left, right[:, :5])


def test_fit_recovers_a_known_linear_sigma():
    rng = np.random.default_rng(0)
    lr = rng.exponential(1.0, 200_000)
    sigma = 0.8 + 0.5 * lr
    error = rng.normal(0, 1, lr.shape) * sigma  # |N(0, s)| has its 68.3th percentile at s
    base, per_lr = fit_sigma_model(error, lr, quantile=0.6827)
    assert base == pytest.approx(0.8, abs=0.08) and per_lr == pytest.approx(0.5, abs=0.05)
    model = disparity_sigma(lr, (base, per_lr))
    assert np.mean(np.abs(error) <= model) == pytest.approx(0.683, abs=0.02)
    with pytest.raises(BackendError, match="samples"):
        fit_sigma_model(error[:50], lr[:50])


def test_frame_model_falls_back_to_the_fixed_one_with_few_trusted_pixels():
    cfg = UncertaintyConfig(sigma_base=1.5, sigma_per_lr=0.25)
    shape = (40, 60)
    net, sgbm, lr = np.ones(shape), np.ones(shape), np.zeros(shape)
    few = np.zeros(shape, bool)
    few[0, :10] = True
    assert frame_sigma_model(net, sgbm, few, lr, cfg) == (1.5, 0.25)


@pytest.mark.parametrize("bad", [dict(sigma_base=-1.0), dict(sgbm_sigma=float("nan")), dict(quantile=1.0),
                                 dict(bands=1), dict(min_trusted=5), dict(disagreement=float("inf")),
                                 dict(edge_radius=-1), dict(edge_radius=2.5), dict(edge_jump=0.0)])
def test_bad_uncertainty_config_is_refused(bad):
    with pytest.raises(BackendError, match="uncertainty"):
        UncertaintyConfig(**bad)


def test_fused_backend_reports_sigma_without_changing_its_disparity(tmp_path):
    frame = make_frame(64, 128, seed=4)
    ckpt = tmp_path / "net.pt"
    save_checkpoint(ckpt, build_model(small_config()))
    with_sigma = make_backend("fused", ckpt)(frame)
    without = FusedBackend(ckpt, uncertainty=UncertaintyConfig(enabled=False))(frame)
    sgbm = make_backend("sgbm")(frame)
    assert without.uncertainty is None and sgbm.uncertainty is None
    np.testing.assert_array_equal(with_sigma.disparity, without.disparity)
    sigma = with_sigma.uncertainty
    assert sigma.shape == frame.left.shape[:2] and sigma.dtype == np.float32
    assert (sigma[sgbm.valid] == 0).all()  # SGBM's trusted pixels: as precise as stereo is assumed
    assert (sigma[~sgbm.valid] > 0).all()  # the network's pixels and the filled border: not
    assert "uncertainty" in make_backend("fused", ckpt).config()


def test_hole_factor_scales_the_networks_sigma_and_disagreement_only_raises_it(tmp_path):
    frame = make_frame(64, 128, seed=5)
    ckpt = tmp_path / "net.pt"
    save_checkpoint(ckpt, build_model(small_config()))
    plain = FusedBackend(ckpt, uncertainty=UncertaintyConfig(hole_factor=1.0, disagreement=0.0, edge_radius=0))(frame).uncertainty
    double = FusedBackend(ckpt, uncertainty=UncertaintyConfig(hole_factor=2.0, disagreement=0.0, edge_radius=0))(frame).uncertainty
    gapped = FusedBackend(ckpt, uncertainty=UncertaintyConfig(hole_factor=1.0, disagreement=0.5, edge_radius=0))(frame).uncertainty
    net = np.isfinite(plain) & (plain > 0)
    assert net.any()
    np.testing.assert_allclose(double[net], 2 * plain[net], rtol=1e-6)
    assert (gapped[net] >= plain[net]).all()
    np.testing.assert_array_equal(gapped[~net], plain[~net])


def test_edge_spread_covers_a_step_within_the_radius_and_leaves_a_ramp_alone():
    disparity = np.tile(np.where(np.arange(40) < 20, 30.0, 10.0).astype(np.float32), (30, 1))  # a 20 px step at x = 20
    disparity[:, 30:] += np.arange(10, dtype=np.float32) * 0.3  # beyond the step's reach: a road-like ramp
    spread = edge_spread(disparity, radius=4, jump=2.0)
    assert spread.dtype == np.float32 and spread.shape == disparity.shape
    assert (spread[:, 16:24] == 20).all()  # within 4 px of the edge (x = 19 | 20): either side's disparity
    assert (spread[:, :15] == 0).all() and (spread[:, 25:] == 0).all()  # the flat side and the 0.3 px/px ramp
    assert not edge_spread(disparity, radius=0, jump=2.0).any()


def test_edge_spread_ignores_non_finite_input_and_refuses_a_non_map():
    disparity = np.full((10, 10), 5.0, np.float32)
    disparity[5, 5] = np.nan
    spread = edge_spread(disparity, radius=1, jump=2.0)
    assert np.isfinite(spread).all() and spread[5, 5] == 5.0 and spread[0, 0] == 0
    with pytest.raises(BackendError, match="edge_spread"):
        edge_spread(np.zeros(10, np.float32), radius=1, jump=2.0)


def test_edge_term_only_raises_the_networks_sigma(tmp_path):
    frame = make_frame(64, 128, seed=5)
    ckpt = tmp_path / "net.pt"
    save_checkpoint(ckpt, build_model(small_config()))
    off = FusedBackend(ckpt, uncertainty=UncertaintyConfig(edge_radius=0))(frame).uncertainty
    on = FusedBackend(ckpt, uncertainty=UncertaintyConfig(edge_radius=8))(frame).uncertainty
    assert (on >= off).all()
    np.testing.assert_array_equal(on[off == 0], 0)  # SGBM's trusted pixels keep sgbm_sigma
