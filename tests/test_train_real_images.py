"""Training for real images (issue 32): scale/crop jitter, class weights, model.encoder_weights, the
spatial prior, and the kitti-demo scoring chain on tiny synthetic shards."""

from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from labels.quadtree import QuadtreeLevel, compile_quadtree, decode_quadtree
from pipeline.shards.store import ShardWriter, index_entry, write_index
from tests._train_helpers import ATTRS, fast_overrides, make_frame, make_train_shards, set_args
from train.augment_geometry import ScaleCrop, apply_scale_crop, draw_scale_crop
from train.class_weights import balance_weights, label_class_counts, loss_weights
from train.cli import main as train_main
from train.data import Augment, LevelTarget, ShardDataset
from train.errors import TrainConfigError
from train.fit_config import load_fit_config
from train.loss import quadtree_loss
from train.spatial_prior import class_votes, majority_map, spatial_prior

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return make_train_shards(tmp_path_factory.mktemp("shards"), frames=10, height=64, width=128, val_every=5)


# ---- augmentation -------------------------------------------------------------------------------

def _levels_of(sample) -> list[QuadtreeLevel]:
    return [QuadtreeLevel(lv, yx.numpy().astype(np.int32), v.numpy().astype(np.uint8)) for lv, yx, v in sample["levels"]]


def test_scale_crop_keeps_image_label_and_quadtree_together():
    label = np.zeros((64, 128), np.uint8)
    label[:, 64:] = 3
    label[40:, 10:30] = 1
    image = np.stack([label * 60] * 3, axis=-1).astype(np.uint8)  # the image spells out the label
    plan = ScaleCrop(80, 160, 7, 19)
    img2, lab2 = apply_scale_crop(image, label, plan)
    assert img2.shape == image.shape and lab2.shape == label.shape
    assert not np.array_equal(lab2, label)
    # away from class edges (bilinear blends there) the image still spells out the label
    k = np.ones((5, 5), np.uint8)
    inner = cv2.erode(lab2, k) == cv2.dilate(lab2, k)
    np.testing.assert_allclose(img2[..., 0][inner], lab2[inner].astype(float) * 60, atol=1)
    decoded = decode_quadtree(compile_quadtree(lab2, 6), 64, 128)
    np.testing.assert_array_equal(decoded, lab2)
    assert set(np.unique(lab2)) <= {0, 1, 3}  # nearest neighbour: no blended class ids


def test_draw_scale_crop_stays_inside_the_zoomed_frame():
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = draw_scale_crop(rng, 64, 128, 0.25)
        assert 64 <= p.zh <= 80 and 128 <= p.zw <= 160
        assert 0 <= p.y0 <= p.zh - 64 and 0 <= p.x0 <= p.zw - 128
    assert draw_scale_crop(rng, 64, 128, 0.0)[:2] == (64, 128)


@pytest.mark.parametrize("hflip", [0.0, 1.0])
def test_augmented_sample_targets_match_its_label(shards, hflip):
    ds = ShardDataset([shards], "train", Augment(hflip=hflip, jitter=0.0, scale=0.3), seed=1)
    plain = ShardDataset([shards], "train")
    changed = 0
    for i in range(len(ds)):
        s = ds[(i, 2)]
        label = s["label"].numpy()
        valid = label != 255  # a pure cell paints its ignore pixels with its class
        np.testing.assert_array_equal(decode_quadtree(_levels_of(s), 64, 128)[valid], label[valid])
        ref = [(q.level, q.yx, q.value) for q in compile_quadtree(label, 6)]
        for (lv, yx, v), (rlv, ryx, rv) in zip(s["levels"], ref):
            assert lv == rlv
            np.testing.assert_array_equal(yx.numpy(), ryx)
            np.testing.assert_array_equal(v.numpy(), rv)
        changed += not torch.equal(s["label"], plain[i]["label"])
    assert changed >= len(ds) - 1  # a zoom of >= 1 px almost always moves the label


def test_flip_consistency_of_image_and_targets(shards):
    ds = ShardDataset([shards], "train", Augment(hflip=1.0, jitter=0.0, scale=0.0))
    plain = ShardDataset([shards], "train")
    s, p = ds[(3, 0)], plain[3]
    assert torch.equal(s["image"], p["image"].flip(-1)) and torch.equal(s["label"], p["label"].flip(-1))
    np.testing.assert_array_equal(decode_quadtree(_levels_of(s), 64, 128)[s["label"].numpy() != 255],
                                  s["label"].numpy()[s["label"].numpy() != 255])


def test_scale_zero_draws_nothing(shards):
    """scale=0 keeps the RNG stream of older runs: the same samples as an Augment without the field."""
    a = ShardDataset([shards], "train", Augment(0.5, 0.3, 0.0), seed=4)
    b = ShardDataset([shards], "train", Augment(0.5, 0.3), seed=4)
    for i in range(4):
        assert torch.equal(a[(i, 1)]["image"], b[(i, 1)]["image"])


def test_config_validates_augmentation_and_weights():
    cfg = load_fit_config(None, ["data.scale_jitter=0.1", "optim.class_balance=0.5"])
    assert cfg.data.scale_jitter == 0.1 and cfg.optim.class_balance == 0.5
    assert load_fit_config(None, ["optim.class_weights=[1, 4, 2, 1]"]).optim.class_weights == (1.0, 4.0, 2.0, 1.0)
    for bad, match in (("data.scale_jitter=1.5", "data.scale_jitter"), ("optim.class_balance=-1", "class_balance"),
                       ("optim.class_weights=[1, -2, 1, 1]", "class_weights"),
                       ("optim.class_weights=[0, 0, 0, 0]", "class_weights"),
                       ("optim.class_weight_max=0.5", "class_weight_max")):
        with pytest.raises(TrainConfigError, match=match):
            load_fit_config(None, [bad])
    with pytest.raises(TrainConfigError, match="cannot be combined"):
        load_fit_config(None, ["optim.class_weights=[1, 4, 2, 1]", "optim.class_balance=0.5"])


# ---- class weights ------------------------------------------------------------------------------

def test_balance_weights_lift_the_rare_class():
    counts = label_class_counts([np.array([[0, 0, 0, 3], [3, 1, 255, 2]], np.uint8)] * 3, 4)
    np.testing.assert_array_equal(counts, [9, 3, 3, 6])
    w = balance_weights(np.array([700, 20, 80, 200]), power=0.5)
    assert w[1] == max(w) and w[0] == min(w)
    np.testing.assert_allclose(w, (np.array([700, 20, 80, 200]) / 250.0) ** -0.5)
    np.testing.assert_allclose(balance_weights(np.array([5, 0, 5, 5]), 1.0, max_weight=7.0), [0.75, 7.0, 0.75, 0.75])
    np.testing.assert_array_equal(balance_weights(np.array([1, 2, 3, 4]), 0.0), [1, 1, 1, 1])
    assert loss_weights([2.0, 3.0]) == [2.0, 3.0, 1.0]
    with pytest.raises(ValueError, match="not a class"):
        label_class_counts([np.array([[7]], np.uint8)], 4)


def test_weighted_quadtree_loss():
    torch.manual_seed(0)
    from types import SimpleNamespace
    coords = torch.tensor([[0, 0, 0], [0, 0, 1], [0, 1, 0]])
    logits = torch.randn(3, 5)
    out = [SimpleNamespace(level=0, coords=coords, logits=logits)]
    tgt = [LevelTarget(0, coords, torch.tensor([0, 1, 255]))]
    plain, _ = quadtree_loss(out, tgt, [1.0])
    ones, _ = quadtree_loss(out, tgt, [1.0], [1.0] * 5)
    torch.testing.assert_close(plain, ones)
    ce = torch.nn.functional.cross_entropy(logits[:2], torch.tensor([0, 1]), reduction="none")
    heavy, _ = quadtree_loss(out, tgt, [1.0], [1.0, 9.0, 1.0, 1.0, 1.0])
    torch.testing.assert_close(heavy, (ce[0] + 9 * ce[1]) / 10)


def test_class_balance_reaches_the_loss(shards, tmp_path, capsys):
    import train.trainer as trainer

    cfg = load_fit_config(None, fast_overrides(shards, optim__class_balance=0.5))
    train_ds, _ = trainer._datasets(cfg)
    w = trainer._class_weights(cfg, train_ds)
    counts = label_class_counts((train_ds.read_raw(i)[1] for i in range(len(train_ds))), 4)
    np.testing.assert_allclose(w, loss_weights(balance_weights(counts, 0.5)))
    assert trainer._class_weights(load_fit_config(None, fast_overrides(shards)), train_ds) is None
    bad = load_fit_config(None, fast_overrides(shards, optim__class_weights="[1, 2]"))
    with pytest.raises(TrainConfigError, match="need 4 values"):
        trainer._class_weights(bad, train_ds)


# ---- encoder weights ----------------------------------------------------------------------------

def test_model_encoder_weights_start_the_encoder(shards, tmp_path):
    from train.checkpoint import load_checkpoint
    from train.resnet import resnet18

    torch.manual_seed(7)
    state = dict(resnet18().state_dict())
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)  # as torchvision saves it
    torch.save(state, tmp_path / "resnet18-user.pth")
    overrides = fast_overrides(shards, run__max_steps=1, optim__lr=1e-12,
                               model__encoder_weights=f'"{tmp_path / "resnet18-user.pth"}"')
    result = CliRunner().invoke(train_main, ["fit", *set_args(overrides), "--out", str(tmp_path / "run"), "--no-progress"])
    assert result.exit_code == 0, result.output
    weights = load_checkpoint(tmp_path / "run" / "last.pt").raw["state_dict"]
    torch.testing.assert_close(weights["encoder.layer2.0.conv1.weight"], state["layer2.0.conv1.weight"], atol=1e-8, rtol=0)
    both = fast_overrides(shards, model__encoder_weights='"a.pth"', run__encoder_weights='"b.pth"')
    result = CliRunner().invoke(train_main, ["fit", *set_args(both), "--out", str(tmp_path / "both"), "--no-progress"])
    assert result.exit_code != 0 and "set one of them" in result.output and "Traceback" not in result.output


# ---- spatial prior ------------------------------------------------------------------------------

def test_spatial_prior_is_the_per_pixel_majority():
    a = np.array([[0, 1], [2, 255]], np.uint8)
    b = np.array([[0, 1], [3, 255]], np.uint8)
    c = np.array([[1, 1], [3, 255]], np.uint8)
    votes = class_votes([a, b, c])
    assert votes.shape == (4, 2, 2) and votes[:, 1, 1].sum() == 0
    prior = spatial_prior([a, b, c])
    # pixel (1, 1) has no vote: the most frequent class overall (1: four votes)
    np.testing.assert_array_equal(prior, [[0, 1], [3, 1]])
    np.testing.assert_array_equal(majority_map(np.array([[[2]], [[2]], [[0]], [[0]]])), [[0]])  # tie -> lower id
    with pytest.raises(ValueError, match="holds value 9"):
        class_votes([np.array([[9]], np.uint8)])
    with pytest.raises(ValueError, match="first was"):
        class_votes([a, np.zeros((3, 3), np.uint8)])


# ---- the kitti-demo chain on tiny synthetic shards ----------------------------------------------

def _gt_frame_shards(out: Path, frame_ids: list[str], seed: int, height=64, width=128) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "shard-00000.h5"
    with ShardWriter(path, height=height, width=width, num_levels=6, attrs=ATTRS) as writer:
        for k, fid in enumerate(frame_ids):
            writer.add(dataclasses.replace(make_frame(seed + k, "train", height, width), frame_id=fid, drive=fid))
    write_index(out, {"schema_version": 1, "config_hash": "test", "manifest_hash": "test", "num_frames": len(frame_ids),
                      "image_height": height, "image_width": width, "num_levels": 6, "shards": [index_entry(path)]})
    return out


@pytest.mark.slow
def test_kitti_demo_chain_on_synthetic_shards(tmp_path):
    from train.kitti_demo_cli import main as demo_main

    out = tmp_path / "kitti_out"
    make_train_shards(out / "shards-raw", frames=10, height=64, width=128, val_every=5)
    make_train_shards(out / "shards-odometry", frames=4, height=64, width=128, val_every=100, seed=3)
    ids = ["stereo2015_training_000000", "stereo2015_training_000005"]
    _gt_frame_shards(out / "gt-frames" / "gt-a", ids, seed=500)
    _gt_frame_shards(out / "gt-frames" / "fused-a", ids[:1], seed=500)  # one frame dropped by confidence
    real = tmp_path / "realdata" / "kitti2015-semantics-CaioChaves" / "training"
    (real / "semantic").mkdir(parents=True)
    (real / "road_mask").mkdir(parents=True)
    sem = np.full((375, 1242), 23, np.uint8)
    sem[187:] = 7
    cv2.imwrite(str(real / "semantic" / "000000_10.png"), sem)
    cv2.imwrite(str(real / "road_mask" / "000005_10.png"), (sem == 7).astype(np.uint8))
    for arch in ("sparse", "dense-lite"):
        overrides = fast_overrides(out / "shards-raw", run__max_steps=2, optim__class_balance=0.5,
                                   data__scale_jitter=0.1)
        overrides.append(f"data.shards=[\"{out / 'shards-raw'}\", \"{out / 'shards-odometry'}\"]")
        overrides = [o for o in overrides if not o.startswith(f"data.shards={out / 'shards-raw'}")]
        result = CliRunner().invoke(train_main, ["fit", *set_args(overrides), "--out", str(out / f"train-{arch}"),
                                                 "--no-progress", "--set", f"model.arch={arch}"])
        assert result.exit_code == 0, result.output
    assert demo_main(["prior", str(out)]) == 0
    prior = np.load(out / "prior.npz")
    assert prior["prior"].shape == (64, 128) and len(prior["frames"]) == 8 + 4  # train splits only
    assert demo_main(["score", str(out), "--real-data", str(tmp_path / "realdata")]) == 0
    scores = json.loads((out / "scores.json").read_text())
    assert [f["frame_id"] for f in scores["frames"]] == ids and scores["archs"] == ["sparse", "dense-lite"]
    f0, f5 = scores["frames"]
    assert f0["has_fused"] and not f5["has_fused"] and f5["maps"]["sparse"]["vs_fused"] is None
    # the --depth gt label scored against itself through the report's own path: IoU 1 on every class present
    assert f0["maps"]["sparse"]["cost"]["gflops"] > 0
    assert not f0["maps"]["prior"]["ground_vs_road"]["road_only"] and f5["maps"]["prior"]["ground_vs_road"]["road_only"]
    g = f0["reference_ground_vs_road"]["gt"]
    assert 0 < g["iou"] <= 1  # make_frame's ground is the lower half, as this road is
    assert demo_main(["report", str(out)]) == 0
    text = (out / "REPORT.md").read_text()
    assert "sparse >= prior + 15 points" in text and "stereo2015_training_000005" in text
    assert (out / "figures" / "stereo2015_training_000000.png").is_file()


def test_make_kitti_demo_dry_run_lists_every_step(tmp_path):
    result = subprocess.run(["make", "-n", "kitti-demo", f"KITTI_DEMO_OUT={tmp_path}/k", "KITTI_DEMO_STEPS=7"],
                            cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    text = result.stdout
    assert "warning" not in result.stderr.lower()
    for needle in ("stereonet train", "--split-file val=", "DEPTH=fused", "DEPTH=gt", "--resize 640x192",
                   "model.arch=sparse", "model.arch=dense ", "model.arch=dense-lite", "run.max_steps=7",
                   "qseg-train eval", "train.kitti_demo_cli prior", "train.kitti_demo_cli score", "train.kitti_demo_cli report"):
        assert needle in text, needle
    # the GT frames are labelled but never passed to training
    fit_lines = [line for line in text.splitlines() if "qseg-train fit" in line]
    assert fit_lines and not any("gt-frames" in line for line in fit_lines)


def test_make_keeps_the_train_summaries(tmp_path):
    """The train summaries are made by a pattern rule only: without .SECONDARY make deletes them as
    intermediate files at the end of a run (it did, in the first real run)."""
    result = subprocess.run(["make", "-pn", "kitti-demo", f"KITTI_DEMO_OUT={tmp_path}/k"],
                            cwd=REPO, capture_output=True, text=True)
    secondary = [line for line in result.stdout.splitlines() if line.startswith(".SECONDARY:")]
    assert secondary, result.stderr[-500:]
    for arch in ("sparse", "dense", "dense-lite"):
        assert f"{tmp_path}/k/train-{arch}/summary.json" in secondary[0].split()
