"""Issue 31 defect 7 and smaller items: `qseg-train predict` bounds its own memory (an image whose crop
the model cannot predict in the memory left is refused in one line, the next image is predicted) and
writes outputs for file names up to NAME_MAX (255 bytes); a manifest name too long for its sidecar
is refused before a CSV is written."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from pipeline.cli import main as pipeline_main
from tests._train_helpers import fast_overrides, make_train_shards
from tests.test_pipeline_labelling import REPO
from train.checkpoint import save_checkpoint
from train.cli import main
from train.config import ModelConfig
from train.fit_config import load_fit_config
from train.model import build_model
from train.predict_budget import BYTES_PER_PIXEL, bytes_per_pixel, pixel_budget


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """An untrained checkpoint of the tiny test model (predicting needs no trained weights)."""
    shards = make_train_shards(tmp_path_factory.mktemp("shards"), frames=4, height=64, width=64, val_every=2)
    cfg = load_fit_config(None, fast_overrides(shards))
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "model.pt"
    save_checkpoint(path, config=cfg.to_dict(), model=build_model(cfg.model), step=0, epoch=0, batch_in_epoch=0)
    return path


def _image(path: Path, width: int, height: int) -> Path:
    cv2.imwrite(str(path), np.random.default_rng(0).integers(0, 255, (height, width, 3), dtype=np.uint8))
    return path


def _address_space(limit: int):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
    return apply


def test_under_a_memory_limit_a_too_large_image_is_refused_and_the_next_one_predicted(checkpoint, tmp_path):
    # Main (as the issue's 8000x8000 PNG under an 8 GB cap): "DefaultCPUAllocator: can't allocate
    # memory" as a traceback, and the rest of the folder not predicted.
    images = tmp_path / "images"
    images.mkdir()
    big = images / "a_big.png"
    cv2.imwrite(str(big), np.zeros((4000, 6000, 3), np.uint8))  # 24 Mpx (under the 67 Mpx decode budget)
    _image(images / "b_small.png", 320, 96)
    out = tmp_path / "pred"
    done = subprocess.run([sys.executable, "-m", "train.cli", "predict", str(checkpoint), str(images), "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=300, preexec_fn=_address_space(3 << 30),
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert sorted(p.name for p in out.iterdir()) == ["b_small.npz", "b_small.png"]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith(f"skipped {big}: its 5984x4000 crop is 23.9 Mpx, more than the "), lines
    assert "of the ulimit -v limit" in lines[0] and "--max-megapixels" in lines[0]
    assert lines[1] == "Error: 1 of 2 image(s) could not be predicted (listed above)"


def test_max_megapixels_sets_the_budget(checkpoint, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    _image(images / "a.png", 320, 96)
    _image(images / "b.png", 96, 64)
    out = tmp_path / "pred"
    result = CliRunner().invoke(main, ["predict", str(checkpoint), str(images), "--out", str(out),
                                       "--max-megapixels", "0.01"])
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert f"skipped {images / 'a.png'}: its 320x96 crop is 0.0 Mpx, more than the 0.0 Mpx" in result.output
    assert sorted(p.name for p in out.iterdir()) == ["b.npz", "b.png"]
    again = CliRunner().invoke(main, ["predict", str(checkpoint), str(images), "--out", str(out), "--max-megapixels", "0"])
    assert again.exit_code == 0, again.output


def test_the_budget_follows_the_memory_limit_and_the_model():
    model = ModelConfig()
    assert bytes_per_pixel(model) == BYTES_PER_PIXEL[("sparse", "resnet18")]
    wider = ModelConfig(decoder_channels=(1024, 512, 256, 128, 128, 128), stem_channels=64)
    assert bytes_per_pixel(wider) == pytest.approx(2 * bytes_per_pixel(model))
    assert pixel_budget(model, 2.5).max_pixels == 2_500_000
    free = pixel_budget(model).max_pixels
    assert 0 < free < 10**12  # this machine has a MemAvailable


def test_outputs_of_names_up_to_255_bytes_are_written(checkpoint, tmp_path):
    # Main: `.NAME.png.XXXXXXXX.tmp` went over NAME_MAX for names of 242+ bytes: "File name too long",
    # and predict stopped at that image.
    images = tmp_path / "images"
    images.mkdir()
    long_name = "n" * 246 + ".png"  # 250 bytes; its outputs NAME.png / NAME.npz too
    _image(images / long_name, 96, 64)
    _image(images / ("c" * 251 + ".png"), 96, 64)  # two inputs of one stem: c..c_png.png is 259 bytes
    _image(images / ("c" * 251 + ".jpg"), 96, 64)
    _image(images / "z.png", 96, 64)
    out = tmp_path / "pred"
    result = CliRunner().invoke(main, ["predict", str(checkpoint), str(images), "--out", str(out)])
    assert "Traceback" not in result.output, result.output
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["n" * 246 + ".npz", "n" * 246 + ".png", "z.npz", "z.png"]), names
    skipped = [line for line in result.output.splitlines() if line.startswith("skipped ")]
    assert len(skipped) == 2 and all("output names are too long" in line for line in skipped), result.output
    assert result.exit_code == 1 and "Error: 2 of 4 image(s) could not be predicted" in result.output


def test_a_manifest_name_too_long_for_its_sidecar_is_refused_before_the_csv(tmp_path):
    # Main: a 240-byte name wrote the CSV and failed on the sidecar's temporary name, leaving the CSV
    # alone (an orphan any reader refuses); a 250-byte name did the same on the sidecar's own name.
    root = tmp_path / "root"
    assert CliRunner().invoke(pipeline_main, ["synth", str(root), "--frames", "2", "--size", "160x64"]).exit_code == 0
    out = tmp_path / "m"
    out.mkdir()
    fits = out / ("a" * 236 + ".csv")  # sidecar a..a.csv.qseg.json: 250 bytes
    result = CliRunner().invoke(pipeline_main, ["manifest", str(root), "-o", str(fits)])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == [fits.name, fits.name + ".qseg.json"]
    too_long = out / ("b" * 246 + ".csv")  # sidecar: 260 bytes
    result = CliRunner().invoke(pipeline_main, ["manifest", str(root), "-o", str(too_long)])
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert "file name too long for its sidecar" in result.output and len(result.output.strip().splitlines()) == 1
    assert not too_long.exists()
