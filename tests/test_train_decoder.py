"""Sparse decoder vs its dense twin, teacher forcing and inference active sets."""

import numpy as np
import pytest
import torch

from tests._model_helpers import MIXED, LevelTarget, all_mixed_targets, blob_labels, quadtree_targets
from train.config import ModelConfig
from train.decoder import SparseDecoder
from train.dense import DenseDecoder
from train.model import ModelInputError, build_model
from train.sparse import SparseIndexError

SMALL = dict(decoder_channels=(16, 16, 8, 8, 8, 8), stem_channels=4)


def twins(encoder="resnet18", seed=0):
    torch.manual_seed(seed)
    sparse = build_model(ModelConfig(arch="sparse", encoder=encoder, **SMALL)).double()
    dense = build_model(ModelConfig(arch="dense", encoder=encoder, **SMALL)).double()
    dense.load_state_dict(sparse.state_dict(), strict=True)
    return sparse, dense


def twin_decoders(seed=0):
    torch.manual_seed(seed)
    cfg = ModelConfig(**SMALL)
    sparse, dense = SparseDecoder(cfg).double(), DenseDecoder(cfg).double()
    dense.load_state_dict(sparse.state_dict(), strict=True)
    return sparse, dense


def random_features(batch, height, width, seed=0):
    g = torch.Generator().manual_seed(seed)
    feats = {s: torch.randn(batch, c, height // s, width // s, generator=g, dtype=torch.float64, requires_grad=True)
             for s, c in zip((4, 8, 16, 32), (64, 128, 256, 512))}
    image = torch.randn(batch, 3, height, width, generator=g, dtype=torch.float64, requires_grad=True)
    return feats, image


@pytest.mark.parametrize("training", [True, False])
def test_all_active_sparse_decoder_equals_dense_twin(training):
    sparse, dense = twin_decoders()
    sparse.train(training), dense.train(training)
    feats, image = random_features(2, 64, 96)
    targets = all_mixed_targets(2, 64, 96)
    out_s, out_d = sparse(feats, image, targets), dense(feats, image, targets)
    for a, b in zip(out_s, out_d):
        assert torch.equal(a.coords, b.coords)
        torch.testing.assert_close(a.logits, b.logits, rtol=1e-10, atol=1e-10)
    if not training:
        return
    inputs = [feats[4], feats[32], image]
    grads_s = torch.autograd.grad(sum(o.logits.square().sum() for o in out_s), list(sparse.parameters()) + inputs)
    grads_d = torch.autograd.grad(sum(o.logits.square().sum() for o in out_d), list(dense.parameters()) + inputs)
    for gs, gd in zip(grads_s, grads_d):
        torch.testing.assert_close(gs, gd, rtol=1e-8, atol=1e-9)
    # Batch-norm running statistics were updated identically (active rows == all cells).
    for (name, bs), bd in zip(sparse.state_dict().items(), dense.state_dict().values()):
        torch.testing.assert_close(bs, bd, msg=name)


def test_whole_models_share_weights_and_agree_when_all_active():
    sparse, dense = twins()
    sparse.eval(), dense.eval()
    image = torch.rand(1, 3, 64, 64, dtype=torch.float64)
    targets = all_mixed_targets(1, 64, 64)
    for a, b in zip(sparse(image, targets), dense(image, targets)):
        torch.testing.assert_close(a.logits, b.logits, rtol=1e-10, atol=1e-10)


def test_state_dict_names_are_shared():
    sparse, dense = twins()
    assert list(sparse.state_dict()) == list(dense.state_dict())


@pytest.mark.parametrize("arch", ["sparse", "dense"])
def test_teacher_forcing_uses_the_reference_active_sets(arch):
    torch.manual_seed(0)
    model = build_model(ModelConfig(arch=arch, **SMALL))
    labels = blob_labels(2, 64, 128, seed=1)
    targets = quadtree_targets(labels)
    out = model(torch.rand(2, 3, 64, 128), targets)
    assert [o.level for o in out] == [5, 4, 3, 2, 1, 0]
    for o, t in zip(out, targets):
        assert torch.equal(o.coords, t.coords)
        assert o.logits.shape == (t.coords.shape[0], 5)
    # The reference tree is not all-or-nothing: some level is partial, so the check above is not vacuous.
    assert 0 < targets[-1].coords.shape[0] < 2 * 64 * 128


def test_teacher_forcing_rejects_a_node_without_an_active_parent():
    model = build_model(ModelConfig(**SMALL))
    targets = quadtree_targets(np.zeros((1, 64, 64), np.uint8))  # one pure class: Q4..Q0 empty
    bad = list(targets)
    bad[2] = LevelTarget(3, torch.tensor([[0, 0, 0]]), torch.tensor([0]))  # Q4 is empty
    with pytest.raises(SparseIndexError, match="parent is not active"):
        model(torch.rand(1, 3, 64, 64), bad)
    out = model(torch.rand(1, 3, 64, 64), targets)  # empty levels are fine
    assert [o.coords.shape[0] for o in out] == [4, 0, 0, 0, 0, 0]


@pytest.mark.parametrize("arch", ["sparse", "dense"])
def test_inference_never_reactivates_a_decided_cell(arch):
    torch.manual_seed(2)
    model = build_model(ModelConfig(arch=arch, **SMALL)).eval()
    # Bias the heads so that roughly half the nodes split: a non-trivial tree.
    for name, mod in model.decoder.levels.items():
        mod.head.bias.data[MIXED] = 0.3
    with torch.no_grad():
        out = model(torch.rand(2, 3, 64, 128))
    assert out[0].coords.shape[0] == 2 * 2 * 4
    decided = torch.zeros(2, 64, 128, dtype=torch.bool)  # pixels covered by a decided (leaf) node
    for above, below in zip(out.levels[:-1], out.levels[1:]):
        split = above.logits.argmax(1) == MIXED
        parents = torch.stack([below.coords[:, 0], below.coords[:, 1] >> 1, below.coords[:, 2] >> 1], 1)
        expect = above.coords[split]
        assert torch.equal(torch.unique(parents, dim=0), torch.unique(expect, dim=0))
        assert below.coords.shape[0] == 4 * expect.shape[0]
        s = 1 << above.level
        for b, r, c in above.coords[~split].tolist():
            decided[b, r * s:(r + 1) * s, c * s:(c + 1) * s] = True
        t = 1 << below.level
        for b, r, c in below.coords.tolist():
            assert not decided[b, r * t:(r + 1) * t, c * t:(c + 1) * t].any()
    assert sum(o.coords.shape[0] for o in out) > out[0].coords.shape[0]  # the tree went deeper than Q5


def test_model_input_errors():
    model = build_model(ModelConfig(**SMALL))
    with pytest.raises(ModelInputError, match="multiples of 32"):
        model(torch.rand(1, 3, 60, 64))
    with pytest.raises(ModelInputError, match="levels"):
        model(torch.rand(1, 3, 64, 64), quadtree_targets(np.zeros((1, 64, 64), np.uint8))[:3])
