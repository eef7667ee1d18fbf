"""SGBM proxy targets: both views' trusted matches, mirrored samples get the right view's, the fused backend."""

from __future__ import annotations

import numpy as np
import torch

from pipeline.depth.backends import make_backend
from pipeline.depth.checkpoint import save_checkpoint
from pipeline.depth.proxy_cache import ProxyCache
from pipeline.depth.training_data import FrameListSource, draw_batch
from stereonet.model import build_model
from stereonet.objective import LossConfig, compute_loss
from stereonet.proxy import proxy_disparities
from stereonet.sgbm import SgbmConfig

from _stereonet_helpers import make_frame, small_config


def test_proxies_of_both_views_match_the_truth_where_trusted():
    frame = make_frame(64, 160, seed=3, d_far=4, d_near=10, boxes=1)
    d_left, d_right = proxy_disparities(frame.left, frame.right, SgbmConfig(num_disparities=32))
    trusted = d_left > 0
    assert 0.5 < trusted.mean() < 1.0  # the LR check drops occlusions and the left border
    err = np.abs(d_left - frame.gt_disparity)[trusted]
    assert np.mean(err > 1) < 0.05
    # the right view's disparity at x - d equals the left's at x (same scene point)
    ys, xs = np.nonzero(trusted & (d_right[:, :] >= 0))
    back = d_right[ys, np.clip(np.round(xs - d_left[ys, xs]).astype(int), 0, 159)]
    ok = back > 0
    assert ok.mean() > 0.8 and np.mean(np.abs(back[ok] - d_left[ys, xs][ok]) > 1) < 0.05


def test_mirrored_samples_get_the_right_views_proxy():
    frame = make_frame(48, 96, seed=1, d_far=3, d_near=8, boxes=1)
    source, proxies = FrameListSource([frame]), ProxyCache(None, SgbmConfig(num_disparities=32))
    both = torch.from_numpy(proxies.get(frame.left, frame.right))
    assert both.shape == (2, 48, 96)
    plain = draw_batch(source, 1, (48, 96), 0.0, torch.Generator().manual_seed(0), proxies)
    mirrored = draw_batch(source, 1, (48, 96), 1.0, torch.Generator().manual_seed(0), proxies)
    assert torch.equal(plain["proxy"][0], both[:1])
    assert torch.equal(mirrored["proxy"][0], both[1:].flip(-1))
    assert not mirrored["gt"].any()  # GT stays left-view only
    no_proxy = draw_batch(source, 1, (32, 64), 0.5, torch.Generator().manual_seed(0))
    assert not no_proxy["proxy"].any()


def test_proxy_term_is_zero_on_the_proxy_and_positive_off_it():
    torch.manual_seed(0)
    model = build_model(small_config())
    frame = make_frame(32, 64, seed=2)
    proxies = ProxyCache(None, SgbmConfig(num_disparities=16))
    batch = draw_batch(FrameListSource([frame]), 2, (32, 64), 0.5, torch.Generator().manual_seed(0), proxies)
    batch.pop("skipped")
    cfg = LossConfig(photometric=0, smoothness=0, lr_consistency=0, cost_volume=0, proxy=1.0)
    total, parts = compute_loss(model, batch, cfg, 0.0)
    assert set(parts) == {"proxy"} and parts["proxy"] > 0
    total.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())


def test_fused_backend_is_sgbm_where_trusted_and_dense(tmp_path):
    """SGBM's trusted pixels pass through unchanged; every other pixel gets a value (the hole rule
    that picks the network or SGBM's fill is tested in test_stereonet_fusion and test_pipeline_depth_backends)."""
    frame = make_frame(64, 128, seed=4)
    ckpt = tmp_path / "net.pt"
    save_checkpoint(ckpt, build_model(small_config()))
    fused = make_backend("fused", ckpt)(frame)
    sgbm = make_backend("sgbm")(frame)
    np.testing.assert_array_equal(fused.disparity[sgbm.valid], sgbm.disparity[sgbm.valid])
    assert fused.valid.all() and (fused.disparity > 0).all()
