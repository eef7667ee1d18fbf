"""Loader round trip against the shard contents: coordinates, values, flips, batching, workers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from labels.quadtree import QuadtreeLevel, decode_quadtree
from pipeline.shards.store import ShardReader
from tests._train_helpers import make_train_shards
from train.data import Augment, ShardDataError, ShardDataset, collate, flip_levels


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return make_train_shards(tmp_path_factory.mktemp("shards"), frames=12, height=64, width=128, per_shard=5)


def _reference(shards, frame_id):
    for path in sorted(shards.glob("shard-*.h5")):
        with ShardReader(path) as r:
            if frame_id in r.frame_ids:
                i = r.frame_ids.index(frame_id)
                return r.read_image(i), r.read_label(i), r.read_levels(i)
    raise KeyError(frame_id)


def test_splits_across_files(shards):
    train, val = ShardDataset([shards], "train"), ShardDataset([shards], "val")
    assert len(train) == 9 and len(val) == 3
    assert not set(train.frame_ids) & set(val.frame_ids)
    assert len(ShardDataset([shards, shards], "val")) == 6
    assert len(ShardDataset([shards], "train", max_frames=4)) == 4


def test_sample_matches_shard(shards):
    ds = ShardDataset([shards], "train")
    s = ds[6]
    image, label, levels = _reference(shards, s["frame_id"])
    assert s["image"].shape == (3, 64, 128) and s["image"].dtype == torch.float32
    np.testing.assert_allclose(s["image"].permute(1, 2, 0).numpy() * 255, image, atol=1e-3)
    np.testing.assert_array_equal(s["label"].numpy(), label)
    assert [lv for lv, _, _ in s["levels"]] == [5, 4, 3, 2, 1, 0]
    for (lv, yx, v), q in zip(s["levels"], levels):
        np.testing.assert_array_equal(yx.numpy(), q.yx)
        np.testing.assert_array_equal(v.numpy(), q.value)


def test_flip_mirrors_the_quadtree(shards):
    ds = ShardDataset([shards], "train", Augment(hflip=1.0, jitter=0.0))
    s = ds[(2, 0)]
    _, label, _ = _reference(shards, s["frame_id"])
    np.testing.assert_array_equal(s["label"].numpy(), label[:, ::-1])
    levels = [QuadtreeLevel(lv, yx.numpy().astype(np.int32), v.numpy().astype(np.uint8)) for lv, yx, v in s["levels"]]
    decoded = decode_quadtree(levels, 64, 128)
    valid = label[:, ::-1] != 255
    np.testing.assert_array_equal(decoded[valid], label[:, ::-1][valid])
    for q in levels:  # still row-major
        key = q.yx[:, 0].astype(np.int64) * 10_000 + q.yx[:, 1]
        assert np.all(np.diff(key) > 0)


def test_flip_levels_by_hand():
    out = flip_levels([(1, np.array([[0, 0], [0, 3], [1, 1]]), np.array([7, 8, 9]))], width=8)
    np.testing.assert_array_equal(out[0][1], [[0, 0], [0, 3], [1, 2]])
    np.testing.assert_array_equal(out[0][2], [8, 7, 9])


def test_augmentation_repeats_per_epoch_and_jitter_changes_pixels(shards):
    ds = ShardDataset([shards], "train", Augment(hflip=0.5, jitter=0.3), seed=3)
    a, b = ds[(1, 4)], ds[(1, 4)]
    assert torch.equal(a["image"], b["image"])
    plain = ShardDataset([shards], "train")[1]["image"]
    assert not torch.equal(a["image"], plain) and not torch.equal(a["image"], plain.flip(-1))
    flips = {bool(torch.equal(ds[(0, e)]["label"], ds[0]["label"].flip(-1)) and
                  not torch.equal(ds[0]["label"], ds[0]["label"].flip(-1))) for e in range(8)}
    assert flips == {True, False}


def test_collate_batch_index(shards):
    ds = ShardDataset([shards], "train")
    batch = collate([ds[0], ds[1], ds[2]])
    assert batch.images.shape == (3, 3, 64, 128) and batch.labels.shape == (3, 64, 128)
    for k, t in enumerate(batch.targets):
        assert t.coords.dtype == torch.int64 and t.value.dtype == torch.int64 and t.coords.shape[1] == 3
        counts = [len(ds[b]["levels"][k][1]) for b in range(3)]
        np.testing.assert_array_equal(torch.bincount(t.coords[:, 0], minlength=3).numpy(), counts)
        np.testing.assert_array_equal(t.coords[t.coords[:, 0] == 1, 1:].numpy(), ds[1]["levels"][k][1].numpy())


def test_workers_see_the_same_data(shards):
    ds = ShardDataset([shards], "train")
    ShardDataset([shards], "train")[0]  # the parent has opened files before the fork
    ds[0]
    serial = [b.images for b in DataLoader(ds, batch_size=3, collate_fn=collate)]
    parallel = [b.images for b in DataLoader(ds, batch_size=3, collate_fn=collate, num_workers=2)]
    assert all(torch.equal(a, b) for a, b in zip(serial, parallel)) and len(serial) == 3


@pytest.mark.parametrize("dirs, split, match", [
    (lambda shards, tmp: [tmp / "nope"], "train", "no such shard directory"),
    (lambda shards, tmp: [tmp], "train", "no index"),
    (lambda shards, tmp: [shards], "test", "no frame of split 'test'"),
    (lambda shards, tmp: [shards, make_train_shards(tmp / "other", frames=2, height=32, width=64)], "train", "HxWxL")],
    ids=["missing", "no-index", "empty-split", "other-size"])
def test_errors_name_the_directory(shards, tmp_path, dirs, split, match):
    with pytest.raises(ShardDataError, match=match):
        ShardDataset(dirs(shards, tmp_path), split)
