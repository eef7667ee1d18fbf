"""Command-line edges: devices, write errors, comma lists, flag names, folders with bad images,
non-finite numbers, damaged stereonet checkpoints.  Every user mistake ends in one line.
Issue 11, section 4 (and the stereonet half of section 3's checkpoint checksums)."""

from __future__ import annotations

import errno
import re
import shutil

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from pipeline.cli import main as pipeline_main
from pipeline.base.devices import DeviceError, resolve_device
from pipeline.base.errors import CheckpointError
from pipeline.base.io_utils import atomic_path, write_error
from pipeline.depth.checkpoint import load_model, read_checkpoint, save_checkpoint as save_stereonet
from stereonet.model import build_model as build_stereonet
from tests._faults_helpers import flip_tensor_byte, one_line_error
from tests._train_helpers import fast_overrides, make_train_shards
from train.checkpoint import save_checkpoint
from train.cli import main as train_main
from train.fit_config import load_fit_config
from train.model import build_model

from _stereonet_helpers import small_config

NO_CUDA = not torch.cuda.is_available()



@pytest.fixture(scope="module")
def train_ckpt(tmp_path_factory):
    """An untrained qseg-train checkpoint of the tiny test model."""
    root = tmp_path_factory.mktemp("train_ckpt")
    shards = make_train_shards(root / "shards", frames=4, height=64, width=64, val_every=2)
    cfg = load_fit_config(None, fast_overrides(shards))
    torch.manual_seed(0)
    path = root / "model.pt"
    save_checkpoint(path, config=cfg.to_dict(), model=build_model(cfg.model), step=0, epoch=0, batch_in_epoch=0)
    return path, shards


# -- --device: one resolver, one line ------------------------------------------------------------

def test_resolve_device():
    assert resolve_device(None).type in ("cpu", "cuda") and resolve_device("CPU") == torch.device("cpu")


@pytest.mark.parametrize("bad", ["banana", "cpu:1", "cuda:x", ""])
def test_resolve_device_refuses(bad):
    with pytest.raises(DeviceError, match="not a device"):
        resolve_device(bad)


@pytest.fixture(scope="module")
def stereo_inputs(tmp_path_factory):
    """A 2-frame synthetic KITTI root and an untrained stereonet checkpoint for it."""
    root = tmp_path_factory.mktemp("stereo")
    result = CliRunner().invoke(pipeline_main, ["synth", str(root / "synth"), "--frames", "2", "--size", "96x64"])
    assert result.exit_code == 0, result.output
    save_stereonet(root / "stereonet.pt", build_stereonet(small_config()), step=0)
    return root / "synth", root / "stereonet.pt"


def _device_commands(tmp_path, ckpt, shards, root, stereo_ckpt):
    """Each command that takes --device, with inputs good enough to reach the device."""
    out = tmp_path / "out"
    return {
        "labels": (pipeline_main, ["labels", root, "--out", out, "--depth", "stereonet", "--checkpoint", stereo_ckpt]),
        "stereonet train": (pipeline_main, ["stereonet", "train", root, "--out", out, "--steps", "1", "--minutes", "0",
                                            "--batch-size", "1", "--crop", "64x32", "--split", "all", "--no-progress"]),
        "stereonet eval": (pipeline_main, ["stereonet", "eval", root, "--backend", "stereonet",
                                           "--checkpoint", stereo_ckpt, "--no-progress"]),
        "stereonet predict": (pipeline_main, ["stereonet", "predict", root, "--backend", "stereonet",
                                              "--checkpoint", stereo_ckpt, "--out", out]),
        "qseg-train eval": (train_main, ["eval", ckpt, "--shards", shards]),
        "qseg-train predict": (train_main, ["predict", ckpt, tmp_path / "image.png", "--out", out]),
    }


COMMANDS = ["labels", "stereonet train", "stereonet eval", "stereonet predict", "qseg-train eval",
            "qseg-train predict"]


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("device", ["banana", pytest.param("cuda", marks=pytest.mark.skipif(
    not NO_CUDA, reason="needs a machine where torch has no CUDA"))])
def test_bad_device_is_one_line_in_every_command(command, device, tmp_path, train_ckpt, stereo_inputs):
    cv2.imwrite(str(tmp_path / "image.png"), np.full((64, 64, 3), 128, np.uint8))
    group, args = _device_commands(tmp_path, *train_ckpt, *stereo_inputs)[command]
    result = CliRunner().invoke(group, [str(a) for a in args] + ["--device", device])
    one_line_error(result, f"--device {device!r}")  # both CLIs: one --device option, one resolver


@pytest.mark.skipif(not NO_CUDA, reason="needs a machine where torch has no CUDA")
def test_fit_with_run_device_cuda_on_a_cpu_torch(train_ckpt, tmp_path):
    _, shards = train_ckpt
    args = ["fit", "--out", str(tmp_path / "run"), "--no-progress"]
    for o in fast_overrides(shards, run__device="cuda"):
        args += ["--set", o]
    one_line_error(CliRunner().invoke(train_main, args), "run.device 'cuda'")


# -- write errors name the user's path, never the hidden temp file ---------------------------------

def test_atomic_path_errors_name_the_real_path(tmp_path):
    target = tmp_path / "m.csv"
    with pytest.raises(OSError) as caught:
        with atomic_path(target) as tmp:
            raise OSError(errno.ENOSPC, "No space left on device", str(tmp))
    assert caught.value.filename == str(target) and caught.value.errno == errno.ENOSPC
    assert write_error(caught.value) == f"{target}: cannot write (No space left on device)"
    assert list(tmp_path.iterdir()) == []
    hidden = OSError(errno.ENOSPC, "No space left on device", str(tmp_path / ".m.csv.n9x0nn83.tmp"))
    assert write_error(hidden) == f"{target}: cannot write (No space left on device)"


def test_a_manifest_on_a_full_disk_names_the_csv(tmp_path, monkeypatch):
    import pipeline.base.io_utils as io_utils

    real = io_utils.os.replace

    def full(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device", str(src))

    root = tmp_path / "synth"
    assert CliRunner().invoke(pipeline_main, ["synth", str(root), "--frames", "2", "--size", "96x64"]).exit_code == 0
    monkeypatch.setattr(io_utils.os, "replace", full)
    result = CliRunner().invoke(pipeline_main, ["manifest", str(root), "--output", str(tmp_path / "m.csv")])
    monkeypatch.setattr(io_utils.os, "replace", real)
    error = one_line_error(result, str(tmp_path / "m.csv"), "No space left on device")
    assert ".tmp" not in error


# -- --set lists and flag names -------------------------------------------------------------------

def test_set_accepts_comma_lists():
    cfg = load_fit_config(None, ["model.decoder_channels=16,16,8,8,8,8", "optim.betas=0.9,0.99",
                                 "model.level_weights=1,1,1,1,1,0.5", 'data.shards=["a", "b"]'])
    assert cfg.model.decoder_channels == (16, 16, 8, 8, 8, 8) and cfg.optim.betas == (0.9, 0.99)
    assert cfg.model.level_weights[-1] == 0.5 and cfg.data.shards == ("a", "b")


def test_a_comma_in_a_shards_path_does_not_split_it(tmp_path):
    # Issue 31: `--set data.shards=runs/a,b` became ("runs/a", "b").
    folder = tmp_path / "shards,v2"
    assert load_fit_config(None, [f"data.shards={folder}"]).data.shards == (str(folder),)
    assert load_fit_config(None, [f'data.shards=["{folder}", "x"]']).data.shards == (str(folder), "x")


@pytest.mark.parametrize("args, flag", [
    (["--frames-per-shard", "0"], "--frames-per-shard"),
    (["--workers", "0"], "--workers"),
    (["--shard-index", "3", "--num-shards", "2"], "--shard-index"),
    (["--close-max", "30"], "--close-max"),
])
def test_labels_option_errors_name_the_flag(args, flag, tmp_path):
    result = CliRunner().invoke(pipeline_main, ["labels", str(tmp_path), "--out", str(tmp_path / "out"),
                                                "--depth", "gt", *args])
    error = one_line_error(result, flag)
    assert not re.search(rf"(?<![-\w]){flag.lstrip('-').replace('-', '_')}", error), error


def test_stereonet_train_option_errors_name_the_flag(tmp_path):
    result = CliRunner().invoke(pipeline_main, ["stereonet", "train", str(tmp_path), "--out", str(tmp_path / "o"),
                                                "--max-disparity", "13"])
    assert "max_disparity" not in one_line_error(result, "--max-disparity")


@pytest.mark.parametrize("option, value", [("--max-disp", "nan"), ("--max-disp", "inf"), ("--max-disp", "0"),
                                           ("--max-disp", "-4")])
def test_stereonet_predict_refuses_a_bad_max_disp(option, value, tmp_path):
    result = CliRunner().invoke(pipeline_main, ["stereonet", "predict", str(tmp_path), "--backend", "sgbm",
                                                "--out", str(tmp_path / "o"), option, value])
    one_line_error(result, option, code=2)


@pytest.mark.parametrize("option", ["--lr", "--minutes"])
def test_stereonet_train_refuses_non_finite_numbers(option, tmp_path):
    result = CliRunner().invoke(pipeline_main, ["stereonet", "train", str(tmp_path), "--out", str(tmp_path / "o"),
                                                option, "nan"])
    one_line_error(result, option, code=2)


# -- qseg-train predict on a folder with bad images ------------------------------------------------

def test_predict_folder_names_bad_images_and_keeps_every_output(train_ckpt, tmp_path):
    ckpt, _ = train_ckpt
    images = tmp_path / "images"
    images.mkdir()
    rng = np.random.default_rng(0)
    cv2.imwrite(str(images / "a_bad_first.png"), rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
    (images / "a_bad_first.png").write_bytes(b"not a png")  # sorts first: must not stop the others
    cv2.imwrite(str(images / "tiny.png"), rng.integers(0, 255, (20, 20, 3), dtype=np.uint8))
    cv2.imwrite(str(images / "x.png"), rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
    cv2.imwrite(str(images / "x.jpg"), rng.integers(0, 255, (64, 64, 3), dtype=np.uint8))
    out = tmp_path / "pred"
    result = CliRunner().invoke(train_main, ["predict", str(ckpt), str(images), "--out", str(out)])
    one_line_error(result, "2 of 4 image(s) could not be predicted")
    assert f"skipped {images / 'a_bad_first.png'}: not a readable image" in result.output
    assert f"skipped {images / 'tiny.png'}: image 20x20 is smaller than one 32x32" in result.output
    assert "2 image(s) predicted" in result.output
    assert sorted(p.name for p in out.iterdir()) == ["x_jpg.npz", "x_jpg.png", "x_png.npz", "x_png.png"]
    assert cv2.imread(str(out / "x_png.png")).shape != cv2.imread(str(out / "x_jpg.png")).shape


# -- stereonet checkpoints carry a checksum too ----------------------------------------------------

def test_a_flipped_byte_in_a_stereonet_checkpoint_is_refused(tmp_path):
    good = tmp_path / "good.pt"
    model = build_stereonet(small_config())
    save_stereonet(good, model, step=3)
    load_model(good)
    bad = tmp_path / "flipped.pt"
    shutil.copyfile(good, bad)
    flip_tensor_byte(bad, max(model.state_dict().values(), key=lambda t: t.numel()))
    with pytest.raises(CheckpointError, match="flipped.pt: checkpoint tensors do not match their stored checksum"):
        read_checkpoint(bad)
    root = tmp_path / "synth"
    assert CliRunner().invoke(pipeline_main, ["synth", str(root), "--frames", "2", "--size", "96x64"]).exit_code == 0
    result = CliRunner().invoke(pipeline_main, ["labels", str(root), "--out", str(tmp_path / "shards"),
                                                "--depth", "stereonet", "--checkpoint", str(bad)])
    one_line_error(result, "flipped.pt", "checksum")
    assert not (tmp_path / "shards" / "index.json").exists()
