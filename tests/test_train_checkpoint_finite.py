"""Issue 31 defect 2: a `qseg-train` checkpoint holding a NaN or inf weight, its checksum recomputed
(so the file itself is intact), is refused by the one loader fit --resume, eval and predict share,
in one line naming the file and the tensor (the stereo loader's check, `check_finite_weights`)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from pipeline.base.pngio import write_rgb
from pipeline.base.tensor_checksum import CHECKSUM_KEY, tensor_checksum
from tests._faults_helpers import one_line_error
from tests._train_helpers import fast_overrides, make_train_shards, set_args
from train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from train.cli import main
from train.fit_config import load_fit_config
from train.model import build_model


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return make_train_shards(tmp_path_factory.mktemp("shards"), frames=6, height=64, width=64, val_every=3)


@pytest.fixture(scope="module")
def good(shards, tmp_path_factory):
    cfg = load_fit_config(None, fast_overrides(shards))
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "model.pt"
    save_checkpoint(path, config=cfg.to_dict(), model=build_model(cfg.model), step=0, epoch=0, batch_in_epoch=0)
    return path


def poisoned(good, path, value=float("nan")) -> str:
    """Copy checkpoint `good` to `path` with one weight set to `value` and the checksum recomputed;
    returns the tensor's name."""
    raw = torch.load(good, map_location="cpu", weights_only=True)
    name = max(raw["state_dict"], key=lambda k: raw["state_dict"][k].numel())
    raw["state_dict"][name].view(-1)[7] = value
    raw[CHECKSUM_KEY] = tensor_checksum(raw)
    torch.save(raw, path)
    return name


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_the_loader_refuses_a_non_finite_weight_naming_file_and_tensor(good, tmp_path, value):
    name = poisoned(good, tmp_path / "nan.pt", value)
    with pytest.raises(CheckpointError, match=f"nan.pt: non-finite weights .* in {name.replace('.', '[.]')}"):
        load_checkpoint(tmp_path / "nan.pt")
    assert load_checkpoint(good).step == 0  # a whole checkpoint still loads


def test_predict_and_eval_refuse_it_in_one_line(good, shards, tmp_path):
    name = poisoned(good, tmp_path / "nan.pt")
    image = tmp_path / "img.png"
    write_rgb(image, np.full((64, 64, 3), 90, np.uint8))
    runner = CliRunner()
    result = runner.invoke(main, ["predict", str(tmp_path / "nan.pt"), str(image), "--out", str(tmp_path / "pred")])
    one_line_error(result, "nan.pt: non-finite weights", name)
    assert not list((tmp_path / "pred").glob("*.npz"))  # nothing predicted
    result = runner.invoke(main, ["eval", str(tmp_path / "nan.pt"), "--shards", str(shards)])
    one_line_error(result, "nan.pt: non-finite weights", name)


@pytest.mark.slow
def test_fit_resume_refuses_a_last_checkpoint_with_a_nan_weight(shards, tmp_path):
    out = tmp_path / "run"
    overrides = fast_overrides(shards, run__max_steps=1)
    first = CliRunner().invoke(main, ["fit", *set_args(overrides), "--out", str(out), "--no-progress"])
    assert first.exit_code == 0, first.output
    shutil.copyfile(out / "last.pt", tmp_path / "good.pt")
    poisoned(tmp_path / "good.pt", out / "last.pt")
    overrides = fast_overrides(shards, run__max_steps=2)
    result = CliRunner().invoke(main, ["fit", *set_args(overrides), "--out", str(out), "--no-progress", "--resume"])
    one_line_error(result, "last.pt: non-finite weights")
