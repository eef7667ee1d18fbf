"""The dense-lite baseline: shapes, loss, and `qseg-train fit` / `eval` through the CLI."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest
import torch
from click.testing import CliRunner

from labels.quadtree import QuadtreeLevel, decode_quadtree
from tests._train_helpers import fast_overrides, make_train_shards, set_args
from train.checkpoint import save_checkpoint
from train.cli import main
from train.config import ModelConfig
from train.dense_lite import DenseOutput, dense_lite_loss
from train.fit_config import load_fit_config
from train.model import build_model


def test_forward_gives_full_resolution_logits_and_loss_ignores_255():
    torch.manual_seed(0)
    model = build_model(ModelConfig(arch="dense-lite")).eval()
    images = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        out = model(images)
    assert isinstance(out, DenseOutput) and out.logits.shape == (2, 4, 64, 96)
    assert out.label_map().shape == (2, 64, 96) and out.label_map().dtype == torch.uint8
    labels = torch.full((2, 64, 96), 255, dtype=torch.uint8)
    labels[0, :10] = 1
    total, per_level = dense_lite_loss(out, labels)
    expected = torch.nn.functional.cross_entropy(out.logits[0, :, :10].permute(1, 2, 0).reshape(-1, 4),
                                                 torch.ones(10 * 96, dtype=torch.long))
    assert total.item() == pytest.approx(expected.item(), rel=1e-5) and per_level.numel() == 0
    assert dense_lite_loss(out, torch.full_like(labels, 255))[0].item() == 0.0
    with pytest.raises(ValueError, match="multiples of 32"):
        model(torch.rand(1, 3, 40, 64))


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return make_train_shards(tmp_path_factory.mktemp("shards"), frames=10, height=64, width=64, val_every=5)


def test_fit_and_eval_dense_lite(shards, tmp_path):
    overrides = fast_overrides(shards, model__arch="dense-lite", run__epochs=3, optim__lr=3e-3,
                               optim__warmup_steps=2)
    result = CliRunner().invoke(main, ["fit", *set_args(overrides), "--out", str(tmp_path), "--no-progress"])
    assert result.exit_code == 0, result.output
    log = pd.read_csv(tmp_path / "train.csv")
    assert len(log) == 12 and log["loss"].iloc[-3:].mean() < log["loss"].iloc[:3].mean()
    result = CliRunner().invoke(main, ["eval", str(tmp_path / "last.pt"), "--shards", str(shards), "--json",
                                       "--device", "cpu", "--boundary-width", "2"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["arch"] == "dense-lite" and report["table3"]["applies"] is False
    assert 0.0 <= report["table1"]["miou"] <= 1.0 and report["boundary"]["width_px"] == 2
    assert report["boundary"]["pixels"] > 0 and report["table4"]["gflops_per_frame"] > 0
    text = CliRunner().invoke(main, ["eval", str(tmp_path / "last.pt"), "--shards", str(shards), "--device", "cpu"])
    assert "Table III: does not apply to dense-lite" in text.output and "Boundary IoU" in text.output


def test_predict_draws_the_quadtree_of_the_dense_map(tmp_path):
    config = load_fit_config(None, ["data.shards=unused", "model.arch=dense-lite"])
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "m.pt", config=config.to_dict(), model=build_model(config.model), step=0, epoch=0,
                    batch_in_epoch=0)
    cv2.imwrite(str(tmp_path / "a.png"), np.random.default_rng(0).integers(0, 255, (70, 100, 3), np.uint8))
    result = CliRunner().invoke(main, ["predict", str(tmp_path / "m.pt"), str(tmp_path / "a.png"), "--out",
                                       str(tmp_path / "out"), "--device", "cpu"])
    assert result.exit_code == 0, result.output
    npz = np.load(tmp_path / "out" / "a.npz")
    levels = [QuadtreeLevel(lv, npz[f"q{lv}_yx"].astype(np.int32), npz[f"q{lv}_value"]) for lv in range(5, -1, -1)]
    painted = decode_quadtree(levels, 64, 96)
    assert painted.shape == (64, 96) and painted.max() < 4  # the leaves cover the crop
