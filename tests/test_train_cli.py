"""`qseg-train fit / eval / predict` through the CLI on a tiny synthetic shard set."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest
import torch
from click.testing import CliRunner

from labels.quadtree import QuadtreeLevel, decode_quadtree
from pipeline.shards.store import ShardReader
import train.trainer as trainer
from tests._train_helpers import fast_overrides, make_train_shards, set_args
from train.checkpoint import load_checkpoint
from train.cli import main


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return make_train_shards(tmp_path_factory.mktemp("shards"), frames=10, height=64, width=64, val_every=5)


def _fit(out, overrides, *extra):
    result = CliRunner().invoke(main, ["fit", *set_args(overrides), "--out", str(out), "--no-progress", *extra])
    return result


@pytest.fixture(scope="module")
def trained(shards, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    result = _fit(out, fast_overrides(shards, run__epochs=4, optim__lr=3e-3, optim__warmup_steps=2))
    assert result.exit_code == 0, result.output
    return out


def test_fit_writes_run_and_lowers_loss(trained):
    log = pd.read_csv(trained / "train.csv")
    assert list(log["step"]) == list(range(1, 17))  # 8 train frames / batch 2 = 4 steps x 4 epochs
    assert log["loss"].iloc[-4:].mean() < 0.7 * log["loss"].iloc[:4].mean()
    val = pd.read_csv(trained / "val.csv")
    assert list(val["epoch"]) == [0, 1, 2, 3] and val["val_miou"].between(0, 1).all()
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["step"] == 16 and summary["train_frames"] == 8 and summary["val_frames"] == 2
    ckpt = load_checkpoint(trained / "last.pt")
    assert ckpt.step == 16 and ckpt.raw["epoch"] == 4 and ckpt.fit_config().data.shards
    best = load_checkpoint(trained / "best.pt")
    assert best.raw["metrics"]["best_miou"] == pytest.approx(val["val_miou"].max(), abs=1e-6)


def test_refuses_to_overwrite_and_to_resume_changed(shards, trained):
    result = _fit(trained, fast_overrides(shards, run__epochs=4))
    assert result.exit_code != 0 and "pass --resume" in result.output
    result = _fit(trained, fast_overrides(shards, run__epochs=4, optim__lr=1.0), "--resume")
    assert result.exit_code != 0 and "optim.lr" in result.output


@pytest.mark.slow
def test_resume_continues_exactly(shards, tmp_path):
    common = dict(run__epochs=6, data__hflip=0.5, data__jitter=0.2)
    a, b = tmp_path / "a", tmp_path / "b"
    assert _fit(a, fast_overrides(shards, run__max_steps=10, **common)).exit_code == 0
    assert load_checkpoint(a / "last.pt").step == 10
    assert _fit(a, fast_overrides(shards, run__max_steps=20, **common), "--resume").exit_code == 0
    assert _fit(b, fast_overrides(shards, run__max_steps=20, **common)).exit_code == 0
    wa, wb = load_checkpoint(a / "last.pt").raw, load_checkpoint(b / "last.pt").raw
    assert wa["step"] == wb["step"] == 20
    for k in wb["state_dict"]:
        assert torch.equal(wa["state_dict"][k], wb["state_dict"][k]), k
    la, lb = pd.read_csv(a / "train.csv"), pd.read_csv(b / "train.csv")
    np.testing.assert_array_equal(la["loss"].to_numpy(), lb["loss"].to_numpy())


def test_nan_loss_stops_and_keeps_last_good_checkpoint(shards, tmp_path, monkeypatch):
    real, calls = trainer.quadtree_loss, {"n": 0}

    def poisoned(output, targets, weights):
        total, per_level = real(output, targets, weights)
        calls["n"] += 1
        return (total * float("nan"), per_level) if calls["n"] == 3 else (total, per_level)

    monkeypatch.setattr(trainer, "quadtree_loss", poisoned)
    result = _fit(tmp_path, fast_overrides(shards, run__checkpoint_every=1))
    assert result.exit_code != 0 and "loss is nan at step 3" in result.output
    assert load_checkpoint(tmp_path / "last.pt").step == 2


def test_encoder_weights_start_the_encoder(shards, tmp_path):
    from train.resnet import resnet18

    torch.manual_seed(123)
    reference = resnet18().state_dict()
    torch.save(reference, tmp_path / "resnet18.pth")
    overrides = fast_overrides(shards, run__max_steps=1, optim__lr=1e-12,
                               run__encoder_weights=f'"{tmp_path / "resnet18.pth"}"')
    assert _fit(tmp_path / "run", overrides).exit_code == 0
    model = load_checkpoint(tmp_path / "run" / "last.pt").raw["state_dict"]
    torch.testing.assert_close(model["encoder.conv1.weight"], reference["conv1.weight"], atol=1e-8, rtol=0)
    result = _fit(tmp_path / "bad", fast_overrides(shards, run__encoder_weights="nowhere.pth"))
    assert result.exit_code != 0 and "nowhere.pth: encoder weights file not found" in result.output


def test_eval_tables(shards, trained):
    result = CliRunner().invoke(main, ["eval", str(trained / "last.pt"), "--shards", str(shards), "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["split"] == "val" and report["frames"] == 2 and report["structure"] == "predicted"
    counts = np.array(report["table2"]["counts"])
    frames = [pd.DataFrame(ShardReader(p).frame_table()) for p in sorted(shards.glob("shard-*.h5"))]
    table = pd.concat(frames)
    table = table[table["split"] == "val"]
    assert counts.sum() == table[["count_ground", "count_close", "count_middle", "count_far"]].to_numpy().sum()
    iou = report["table1"]["iou"]
    assert report["table1"]["miou"] == pytest.approx(np.nanmean(list(iou.values())))
    ref_area = table[[f"leaf_area_q{lv}" for lv in range(5, -1, -1)]].to_numpy().sum(0)
    np.testing.assert_allclose(report["table3"]["reference_percent"], 100 * ref_area / ref_area.sum())
    assert sum(report["table3"]["predicted_percent"]) == pytest.approx(100)
    cost = report["table4"]
    assert cost["params"] > 1e6 and cost["gflops_per_frame"] > 0 and cost["ms_per_frame"] > 0
    assert cost["peak_memory_mb"] >= cost["weights_mb"] == pytest.approx(cost["params"] * 4 / 2**20)
    oracle = CliRunner().invoke(main, ["eval", str(trained / "last.pt"), "--shards", str(shards),
                                       "--structure", "oracle"])
    assert oracle.exit_code == 0 and "Table IV" in oracle.output and "oracle structure" in oracle.output


def test_eval_and_predict_errors(shards, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    result = CliRunner().invoke(main, ["eval", str(bad), "--shards", str(shards)])
    assert result.exit_code != 0 and "bad.pt: unreadable checkpoint" in result.output


def test_predict_writes_what_it_says(trained, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    rng = np.random.default_rng(0)
    cv2.imwrite(str(images / "odd.png"), rng.integers(0, 255, (75, 140, 3), dtype=np.uint8))
    cv2.imwrite(str(images / "small.jpg"), rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
    out = tmp_path / "pred"
    result = CliRunner().invoke(main, ["predict", str(trained / "last.pt"), str(images), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    written = json.loads(result.output)
    assert sorted(p.name for p in out.iterdir()) == ["odd.npz", "odd.png", "small.npz", "small.png"]
    assert {w["png"] for w in written} == {str(out / "odd.png"), str(out / "small.png")}
    nodes = np.load(out / "odd.npz")
    np.testing.assert_array_equal(nodes["crop"], [6, 11, 128, 64])  # centred, bottom rows kept
    levels = [QuadtreeLevel(lv, nodes[f"q{lv}_yx"].astype(np.int32), nodes[f"q{lv}_value"]) for lv in range(5, -1, -1)]
    assert 4 not in levels[-1].value
    assert (decode_quadtree(levels, 64, 128) != 255).all()  # the predicted leaves tile the crop
    assert cv2.imread(str(out / "odd.png")).shape[1] > 2 * 128


def test_predict_skips_an_image_over_the_pixel_budget_and_predicts_the_rest(trained, tmp_path):
    # Issue 21 item 6: a 1 MB PNG of 20000x20000 zeros took 15.8 GB and a traceback; one whose header
    # says 100000x100000 aborted the folder with a cv2 traceback, no image written.
    from tests.test_pipeline_image_header import crafted_jpeg, crafted_png
    images = tmp_path / "images"
    images.mkdir()
    cv2.imwrite(str(images / "good.png"), np.random.default_rng(0).integers(0, 255, (64, 96, 3), dtype=np.uint8))
    (images / "huge.png").write_bytes(crafted_png(20000, 20000))
    (images / "absurd.png").write_bytes(crafted_png(100000, 100000))
    (images / "wide.jpg").write_bytes(crafted_jpeg(40000, 10))
    out = tmp_path / "pred"
    result = CliRunner().invoke(main, ["predict", str(trained / "last.pt"), str(images), "--out", str(out)])
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert sorted(p.name for p in out.iterdir()) == ["good.npz", "good.png"]
    skipped = [line for line in result.output.splitlines() if line.startswith("skipped ")]
    assert len(skipped) == 3, result.output
    for name in ("huge.png", "absurd.png", "wide.jpg"):
        assert any(name in line and "its header says" in line for line in skipped), result.output
    assert "Error: 3 of 4 image(s) could not be predicted" in result.output
