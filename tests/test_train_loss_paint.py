"""Loss (paper Eq. 3/4), painting and config validation."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tests._model_helpers import IGNORE, LevelTarget, blob_labels, quadtree_targets
from train.config import ModelConfig
from train.errors import TrainConfigError
from train.decoder import LevelOutput
from train.loss import LossInputError, quadtree_loss
from train.model import QuadtreeOutput
from train.paint import paint


def fake_output(targets, seed=0):
    g = torch.Generator().manual_seed(seed)
    levels = [LevelOutput(t.level, t.coords.clone(), torch.randn(t.coords.shape[0], 5, generator=g, requires_grad=True))
              for t in targets]
    return QuadtreeOutput(levels, 2, (64, 128))


def test_loss_is_weighted_sum_of_per_level_means_without_ignore():
    targets = quadtree_targets(blob_labels(2, 64, 128, seed=3, ignore_frac=0.3))
    out = fake_output(targets)
    weights = (1.0, 0.5, 2.0, 1.0, 0.0, 3.0)
    total, per_level = quadtree_loss(out, targets, weights)
    manual = []
    for o, t in zip(out, targets):
        keep = t.value != IGNORE
        assert keep.any()
        manual.append(F.cross_entropy(o.logits[keep], t.value[keep]))  # mean over that level's valid nodes
    torch.testing.assert_close(per_level, torch.stack(manual))
    torch.testing.assert_close(total, sum(w * m for w, m in zip(weights, manual)))
    assert any((t.value == IGNORE).any() for t in targets)  # ignore nodes were really there
    total.backward()
    assert out[0].logits.grad is not None


def test_level_with_only_ignore_nodes_contributes_zero():
    targets = [LevelTarget(5 - i, torch.zeros(1, 3, dtype=torch.long) + torch.tensor([0, 0, i]), torch.tensor([IGNORE]))
               for i in range(6)]
    total, per_level = quadtree_loss(fake_output(targets), targets, (1.0,) * 6)
    assert float(total.detach()) == 0.0 and per_level.shape == (6,)


def test_loss_rejects_outputs_on_other_nodes():
    targets = quadtree_targets(blob_labels(2, 64, 128))
    out = fake_output(targets)
    out.levels[2].coords = out.levels[2].coords.flip(0)
    with pytest.raises(LossInputError, match="level 3"):
        quadtree_loss(out, targets, (1.0,) * 6)


def test_paint_of_the_reference_tree_reproduces_the_label_map():
    labels = blob_labels(2, 64, 128, seed=5)
    targets = quadtree_targets(labels)
    levels = []
    for t in targets:  # an oracle: logits one-hot on the reference value (ignore leaves -> class 0)
        v = torch.where(t.value == IGNORE, 0, t.value)
        levels.append(LevelOutput(t.level, t.coords, F.one_hot(v, 5).float()))
    painted = paint(QuadtreeOutput(levels, 2, (64, 128)), 2, 64, 128).numpy()
    assert painted.dtype == np.uint8 and painted.shape == (2, 64, 128)
    valid = labels != IGNORE
    assert np.array_equal(painted[valid], labels[valid])


def test_config_roundtrip():
    cfg = ModelConfig(arch="dense", encoder="resnet50", decoder_channels=[8, 8, 8, 8, 8, 8])
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg and cfg.decoder_channels == (8,) * 6


@pytest.mark.parametrize("bad, match", [
    (dict(arch="octree"), "model.arch='octree'"), (dict(encoder="vgg"), "model.encoder"),
    (dict(num_levels=5), "num_levels=5"), (dict(decoder_channels=(8, 8)), "decoder_channels"),
    (dict(level_weights=(1, 1, 1, 1, 1, -1)), "level_weights")])
def test_config_validation(bad, match):
    with pytest.raises(TrainConfigError, match=match):
        ModelConfig(**bad)


def test_config_refuses_an_unknown_key():
    with pytest.raises(TrainConfigError, match="unknown key"):
        ModelConfig.from_dict({"arch": "sparse", "chanels": 3})


def test_helper_trees_match_labels_quadtree():
    # The model tests build their targets with tests/_model_helpers; they must be the contract's trees.
    from labels.quadtree import compile_quadtree
    labels = blob_labels(2, 64, 128, seed=9)
    ours = quadtree_targets(labels)
    for b in range(2):
        for mine, ref in zip(ours, compile_quadtree(labels[b], 6)):
            keep = mine.coords[:, 0] == b
            assert mine.level == ref.level
            assert np.array_equal(mine.coords[keep, 1:].numpy(), ref.yx.astype(np.int64))
            assert np.array_equal(mine.value[keep].numpy(), ref.value.astype(np.int64))
