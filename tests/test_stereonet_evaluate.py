"""Depth evaluation: KITTI-style fill, metrics against hand-computed cases, and the eval CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.depth.backends import make_backend
from pipeline.depth.scores import evaluate_frames
from stereonet.evaluate import d1_exceeds, depth_metrics, disparity_metrics, fill_invalid, frame_metrics, summarize

from _stereonet_helpers import make_frame


def test_fill_invalid_takes_the_farther_neighbour():
    disp = np.array([[0, 5, 0, 0, 3, 0], [0, 0, 0, 0, 0, 0]], np.float32)
    valid = disp > 0
    np.testing.assert_array_equal(fill_invalid(disp, valid), [[5, 5, 3, 3, 3, 3], [0, 0, 0, 0, 0, 0]])


def test_disparity_metrics_hand_case():
    gt = np.array([[10, 10, 10, 10, 0]], np.float32)
    pred = np.array([[10, 11.5, 14, 10, 99]], np.float32)  # the last pixel has no GT
    m = disparity_metrics(pred, gt)
    assert m["epe"] == pytest.approx(5.5 / 4)
    assert m["d1_all"] == pytest.approx(0.25)  # only the 4 px error is > 3 px and > 5 %
    assert (m["bad1"], m["bad2"], m["bad3"]) == (0.5, 0.25, 0.25)


def test_depth_metrics_hand_case():
    gt = np.array([[10.0, 20.0, 1.0]], np.float32)  # fx * B = 100: depths 10 m, 5 m, 100 m (beyond the cap)
    m = depth_metrics(np.array([[10.0, 25.0, 1.0]], np.float32), gt, 100.0, 1.0)
    # pixel 1: 10 m vs 10 m; pixel 2: 4 m vs 5 m; pixel 3 is ignored (GT farther than 80 m)
    assert m["abs_rel"] == pytest.approx(0.1)
    assert m["rmse"] == pytest.approx(np.sqrt(0.5))
    assert m["delta1"] == pytest.approx(0.5)  # 5 m / 4 m = 1.25 is not < 1.25


def test_frame_metrics_without_calibration_has_nan_depth():
    gt = np.full((4, 4), 8.0, np.float32)
    m = frame_metrics(gt.copy(), np.ones((4, 4), bool), gt, None, None)
    assert m["epe"] == 0 and m["density"] == 1 and np.isnan(m["abs_rel"])


def test_evaluate_frames_gt_is_perfect_and_frames_without_gt_are_skipped():
    frames = [make_frame(32, 64, seed=s) for s in range(2)] + [make_frame(32, 64, seed=9, with_gt=False)]
    rows = evaluate_frames(frames, make_backend("gt"))
    assert [r["frame_id"] for r in rows] == ["test_000000", "test_000001"]
    s = summarize(rows)
    assert s["frames"] == 2 and s["epe"] == 0 and s["d1_all"] == 0 and s["delta1"] == 1 and s["seconds"] >= 0


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "k"
    res = CliRunner().invoke(main, ["synth", str(root), "--frames", "2", "--size", "160x64", "--seed", "1"])
    assert res.exit_code == 0, res.output
    return root


@pytest.mark.parametrize("backend", ["gt", "sgbm"])
def test_cli_eval_json(synth_root, backend):
    res = CliRunner().invoke(main, ["stereonet", "eval", str(synth_root), "--backend", backend, "--json", "--no-progress"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.output)
    assert report["backend"]["backend"] == backend and report["summary"]["frames"] == 2
    assert set(report["summary"]) >= {"epe", "d1_all", "bad1", "bad2", "bad3", "abs_rel", "rmse", "delta1", "seconds"}
    if backend == "gt":
        assert report["summary"]["epe"] == 0
    else:
        assert 0 <= report["summary"]["d1_all"] <= 1 and report["summary"]["density"] < 1


def test_cli_eval_errors(synth_root, tmp_path):
    res = CliRunner().invoke(main, ["stereonet", "eval", str(synth_root), "--backend", "stereonet",
                                    "--checkpoint", str(tmp_path / "nope.pt")])
    assert res.exit_code == 1 and "nope.pt: no such checkpoint file" in res.output
    res = CliRunner().invoke(main, ["stereonet", "eval", str(synth_root), "--backend", "sgbm", "--split", "nope"])
    assert res.exit_code == 1 and "no frames in split 'nope'" in res.output


def test_d1_exceeds_needs_both_3_px_and_5_percent():
    err = np.array([3.0, 3.5, 3.5, 5.0, 5.0], np.float32)
    ref = np.array([10.0, 60.0, 80.0, 99.0, 101.0], np.float32)  # 5 %: 0.5, 3, 4, 4.95, 5.05 px
    assert d1_exceeds(err, ref).tolist() == [False, True, False, True, False]
