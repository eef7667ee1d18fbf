"""The fused backend's speed-ups keep its values: SGBM matched once per frame, a CPU inference model
(BatchNorm folded, channels-last weights).

No timing is asserted here (benchmarks/bench_scale.py measures them): these tests check that the
fast paths are taken and that they give the values of the slow ones.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import stereonet.sgbm as sgbm
from pipeline.cli import main
from pipeline.depth.backends import make_backend
from pipeline.shards.store import read_index
from pipeline.depth.checkpoint import save_checkpoint
from pipeline.synth import SynthConfig, write_synth
from stereonet.model import build_model, fast_cpu_inference

from _stereonet_helpers import make_frame, small_config


@pytest.fixture
def counted_matches(monkeypatch):
    """The number of SGBM pair matches (both views) made while the test runs."""
    calls = []
    real = sgbm._match_both
    monkeypatch.setattr(sgbm, "_match_both", lambda *a: calls.append(1) or real(*a))
    monkeypatch.setattr(sgbm, "_LAST", None)
    return calls


def test_the_same_pair_is_matched_once(counted_matches):
    frame = make_frame(64, 128, seed=1)
    cfg = sgbm.SgbmConfig()
    d_l, d_r = sgbm.sgbm_both_views(frame.left, frame.right, cfg)
    again = sgbm.sgbm_both_views(frame.left.copy(), frame.right.copy(), cfg)  # equal pixels, other arrays
    assert len(counted_matches) == 1 and again[0] is d_l and again[1] is d_r
    assert not d_l.flags.writeable  # a caller cannot change what the next one gets
    fresh = sgbm._match_both(frame.left, frame.right, cfg)
    np.testing.assert_array_equal(fresh[0], d_l)
    np.testing.assert_array_equal(fresh[1], d_r)
    counted_matches.clear()
    edited = frame.left.copy()
    edited[10, 20, 0] ^= 1
    sgbm.sgbm_both_views(edited, frame.right, cfg)  # one pixel differs: matched again
    sgbm.sgbm_both_views(edited, frame.right, sgbm.SgbmConfig(block_size=7))  # another config: again
    assert len(counted_matches) == 2
    sgbm.forget_last_match()  # what a benchmark timing one frame does before each repetition
    sgbm.sgbm_both_views(edited, frame.right, sgbm.SgbmConfig(block_size=7))
    assert len(counted_matches) == 3


def test_a_fused_labels_run_matches_each_scored_frame_once(tmp_path, counted_matches):
    """Scoring a fused run against SGBM reuses the match the backend made (it ran twice before)."""
    root = tmp_path / "k"
    write_synth(root, SynthConfig(frames=3, layout="stereo2015", width=256, height=96, seed=5), progress=False)
    ckpt = tmp_path / "net.pt"
    save_checkpoint(ckpt, build_model(small_config()))
    result = CliRunner().invoke(main, ["labels", str(root), "--out", str(tmp_path / "out"), "--depth", "fused",
                                       "--checkpoint", str(ckpt), "--no-progress", "--score-frames", "3"])
    assert result.exit_code == 0, result.output
    scores = read_index(tmp_path / "out")["depth_scores"]
    assert scores["frames"] == 3 and "sgbm" in scores
    assert len(counted_matches) == 3


def test_fast_cpu_inference_keeps_the_predictions():
    torch.manual_seed(0)
    model = build_model(small_config())
    for module in model.modules():  # running stats away from (0, 1), as a trained model has
        if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
    model.eval()
    with pytest.raises(ValueError, match="eval mode"):
        fast_cpu_inference(copy.deepcopy(model).train())
    fast = fast_cpu_inference(copy.deepcopy(model))
    assert not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in fast.modules())
    conv = next(m for m in fast.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    frame = make_frame(64, 128, seed=2)
    to_t = lambda a: torch.from_numpy(a).permute(2, 0, 1)[None].float() / 255.0  # noqa: E731
    with torch.inference_mode():
        slow_d = model.predict(to_t(frame.left), to_t(frame.right))
        fast_d = fast.predict(to_t(frame.left), to_t(frame.right))
    assert not torch.equal(slow_d, torch.zeros_like(slow_d))
    torch.testing.assert_close(fast_d, slow_d, rtol=0, atol=1e-3)


def test_the_cpu_stereonet_backend_uses_the_fast_model(tmp_path):
    ckpt = tmp_path / "net.pt"
    save_checkpoint(ckpt, build_model(small_config()))
    backend = make_backend("stereonet", checkpoint=ckpt, device="cpu")
    convs = [m for m in backend.model.modules() if isinstance(m, torch.nn.Conv2d)]
    assert convs and all(m.weight.is_contiguous(memory_format=torch.channels_last) for m in convs)
    assert not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in backend.model.modules())
