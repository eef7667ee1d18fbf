"""Depth backends: documented shapes, dtypes and units; SGBM accuracy on a known scene; bad inputs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from labels.errors import FrameError
from pipeline.depth.backends import BACKENDS, DepthResult, depth_from_disparity, make_backend
from pipeline.base.frames import StereoFrame
from pipeline.depth.checkpoint import save_checkpoint
from stereonet.errors import BackendError
from stereonet.model import build_model
from stereonet.sgbm import SgbmConfig, lr_check, sgbm_disparity

from _stereonet_helpers import make_frame, small_config

SMALL = small_config()


def _check_result(res: DepthResult, frame: StereoFrame) -> None:
    h, w = frame.left.shape[:2]
    assert res.disparity.shape == res.valid.shape == res.depth.shape == (h, w)
    assert res.disparity.dtype == np.float32 and res.depth.dtype == np.float32 and res.valid.dtype == bool
    v = res.valid
    # depth in metres: Z = fx * B / d on valid pixels, 0 elsewhere
    np.testing.assert_allclose(res.depth[v], frame.calib.fx * frame.calib.baseline / res.disparity[v], rtol=1e-5)
    assert (res.depth[~v] == 0).all() and (res.disparity[~v] == 0).all()
    assert (res.disparity[v] > 0).all()


def test_backend_names():
    assert set(BACKENDS) == {"stereonet", "sgbm", "gt", "fused"}


def test_gt_backend_returns_the_frames_gt():
    frame = make_frame(48, 96, seed=3)
    res = make_backend("gt")(frame)
    _check_result(res, frame)
    np.testing.assert_array_equal(res.disparity, frame.gt_disparity)
    assert make_backend("gt").config() == {"backend": "gt"}


def test_gt_backend_without_gt_is_an_error():
    frame = make_frame(48, 96, seed=3, with_gt=False)
    with pytest.raises(BackendError, match="test_000003.*ground-truth"):
        make_backend("gt")(frame)


def test_sgbm_backend_accuracy_and_left_border():
    frame = make_frame(96, 256, seed=4, d_far=6, d_near=20, boxes=2)
    backend = make_backend("sgbm")
    res = backend(frame)
    _check_result(res, frame)
    err = np.abs(res.disparity - frame.gt_disparity)[res.valid]
    assert res.valid.mean() > 0.5 and np.median(err) < 0.5
    assert not res.valid[:, :6].any()  # the right camera sees nothing at x < d
    assert backend.config()["backend"] == "sgbm"


def test_lr_check_hand_case():
    d_l = np.array([[0.0, 1.0, 2.0, 2.0, 2.0]], np.float32)
    d_r = np.array([[2.0, 1.0, 2.0, 5.0, 0.0]], np.float32)
    # x=1 -> right x=0 (2 vs 1: off by 1, kept); x=2 -> right x=0 (2 vs 2); x=3 -> right 1 (1 vs 2);
    # x=4 -> right 2 (2 vs 2); x=0 has d=0 (invalid)
    np.testing.assert_array_equal(lr_check(d_l, d_r, 0.5), [[False, False, True, False, True]])
    np.testing.assert_array_equal(lr_check(d_l, d_r, 1.0), [[False, True, True, True, True]])


def test_stereonet_backend_shapes_any_size(tmp_path):
    ckpt = tmp_path / "net.pt"
    save_checkpoint(ckpt, build_model(SMALL), step=0)
    backend = make_backend("stereonet", checkpoint=ckpt, device="cpu")
    frame = make_frame(45, 101, seed=5)  # not a multiple of 8: padded and cropped back inside
    res = backend(frame)
    _check_result(res, frame)
    xs = np.arange(101)[None, :]
    assert not (res.valid & (xs - res.disparity < 0)).any()
    cfg = backend.config()
    assert cfg["backend"] == "stereonet" and len(cfg["checkpoint_sha256"]) == 64 and cfg["model_config"] == SMALL.to_dict()


@pytest.mark.parametrize("name, checkpoint, match", [("mono", None, "unknown depth backend 'mono'"),
                                                     ("fused", "missing.pt", "no such checkpoint"),
                                                     ("stereonet", "missing.pt", "no such checkpoint")])
def test_make_backend_errors(tmp_path, name, checkpoint, match):
    with pytest.raises(BackendError, match=match):
        make_backend(name, checkpoint=None if checkpoint is None else tmp_path / checkpoint)


_FRAME = make_frame(32, 64, seed=6)


@pytest.mark.parametrize("error, match, call", [
    (FrameError, "size mismatch", lambda: dataclasses.replace(_FRAME, right=_FRAME.right[:, :60])),
    (BackendError, "baseline",
     lambda: depth_from_disparity(np.ones((2, 2), np.float32), np.ones((2, 2), bool), 700.0, 0.0)),
    (BackendError, "one size", lambda: sgbm_disparity(_FRAME.left, _FRAME.right[:, :60], SgbmConfig())),
    (BackendError, "block_size", lambda: SgbmConfig(block_size=4))],
    ids=["frame-size", "baseline", "sgbm-size", "block-size"])
def test_bad_geometry_is_an_error(error, match, call):
    with pytest.raises(error, match=match):
        call()


def test_fused_backend_is_dense_and_keeps_sgbm_where_it_is_trusted(tmp_path):
    from stereonet.evaluate import fill_invalid

    ckpt = tmp_path / "net.pt"
    save_checkpoint(ckpt, build_model(SMALL), step=0)
    frame = make_frame(96, 256, seed=4, d_far=6, d_near=20, boxes=2)
    fused = make_backend("fused", checkpoint=ckpt, device="cpu")(frame)
    _check_result(fused, frame)
    classic = make_backend("sgbm")(frame)
    network = make_backend("stereonet", checkpoint=ckpt, device="cpu")
    net = network(frame)
    assert fused.valid.all()  # every pixel answers, the left border included
    np.testing.assert_array_equal(fused.disparity[classic.valid], classic.disparity[classic.valid])
    # Before the hole median (hole_median_passes 0), in SGBM's holes each pixel is the network's value,
    # SGBM's own row fill or one of SGBM's unchecked matches (the left view's, the right view's carried
    # over; stereonet.fusion); at the image border (the network's x - d < 0) the nearer of its guess
    # there and the fill, or an unchecked match.  The median (the default) then changes holes only.
    from stereonet.fusion import FusionConfig, right_to_left
    from stereonet.sgbm import sgbm_both_views

    picked = make_backend("fused", checkpoint=ckpt, device="cpu", fusion=FusionConfig(hole_median_passes=0))(frame)
    np.testing.assert_array_equal(picked.disparity[classic.valid], fused.disparity[classic.valid])
    assert (picked.disparity != fused.disparity).any()

    filled = fill_invalid(classic.disparity, classic.valid)
    hole = ~classic.valid & classic.valid.any(axis=1, keepdims=True)
    guess = network.disparity(frame.left, frame.right)
    border = hole & ~net.valid
    assert border.any()
    d_l, d_r = sgbm_both_views(frame.left, frame.right, SgbmConfig())
    took_net = np.isclose(picked.disparity, net.disparity)
    took_fill = np.isclose(picked.disparity, filled)
    took_sgbm = np.isclose(picked.disparity, d_l) | np.isclose(picked.disparity, right_to_left(d_r))
    assert (took_net | took_fill | took_sgbm)[hole & ~border].all()
    assert (np.isclose(picked.disparity, np.maximum(guess, filled)) | took_sgbm)[border].all()
    assert 0 < fused.confidence["confidence"] <= 1 and set(fused.confidence["terms"]) >= {"sgbm_density"}
    # The network terms: computed by the backends with a network, left out by sgbm (it has none).
    assert {"agreement", "net_lr"} <= set(fused.confidence["terms"]) and "agreement" in net.confidence["terms"]
    assert not {"agreement", "net_lr"} & set(classic.confidence["terms"]) and 0 < classic.confidence["confidence"] <= 1
    # The row fill's term: the sgbm backend's alone (its depth is SGBM's matches row-filled).
    assert "fill_consistency" in classic.confidence["terms"]
    assert "fill_consistency" not in fused.confidence["terms"] and "fill_consistency" not in net.confidence["terms"]


def test_an_uncertainty_config_is_for_the_fused_backend_only():
    from stereonet.uncertainty import UncertaintyConfig

    with pytest.raises(BackendError, match="'sgbm' reports no uncertainty"):
        make_backend("sgbm", uncertainty=UncertaintyConfig(edge_radius=0))


def test_only_the_sgbm_backend_records_the_row_fill_confidence_term(tmp_path):
    """The provenance of each backend's confidence names the terms it computes (and so what its
    labelling runs hash): fill_consistency for sgbm, whose depth is SGBM's row fill, not for the others."""
    ckpt = tmp_path / "net.pt"
    save_checkpoint(ckpt, build_model(SMALL), step=0)
    for name in ("sgbm", "stereonet", "fused"):
        conf = make_backend(name, None if name == "sgbm" else ckpt).config()["confidence"]
        assert ("fill_consistency" in conf["weights"]) == ("fill_jump_max" in conf) == (name == "sgbm"), name
