"""CUDA paths of the trainer (mixed precision, nccl-free single GPU); skipped without a GPU."""

from __future__ import annotations

import pytest
import torch
from click.testing import CliRunner

from tests._train_helpers import fast_overrides, make_train_shards, set_args
from train.checkpoint import load_checkpoint
from train.cli import main

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]


@pytest.mark.parametrize("arch", ["sparse", "dense"])
def test_amp_fit_on_cuda(tmp_path, arch):
    shards = make_train_shards(tmp_path / "shards", frames=10, height=64, width=64, val_every=5)
    overrides = fast_overrides(shards, run__device="cuda", run__amp="true", run__epochs=1, model__arch=arch,
                               run__deterministic="false")
    result = CliRunner().invoke(main, ["fit", *set_args(overrides), "--out", str(tmp_path / "run"), "--no-progress"])
    assert result.exit_code == 0, result.output
    ckpt = load_checkpoint(tmp_path / "run" / "last.pt")
    assert ckpt.step == 4 and ckpt.raw["scaler"]  # the grad scaler's state is checkpointed
