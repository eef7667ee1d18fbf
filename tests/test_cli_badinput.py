"""Bad input through the CLI: each case is one line naming the file and the cause, never a traceback.

These are the cases the cross-cutting QA pass found unhandled (an --out that cannot be made, torch's
multi-sentence checkpoint messages); the other bad-input cases have tests in their own areas.
"""

from __future__ import annotations

import pytest
import torch
from click.testing import CliRunner

from pipeline.cli import main as pipeline_main
from tests._train_helpers import make_train_shards
from train.checkpoint import save_checkpoint
from train.cli import main as train_main
from train.fit_config import load_fit_config
from train.model import build_model

SMALL = ["model.decoder_channels=[16, 8, 8, 8, 8, 8]", "model.stem_channels=4"]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Tiny shards, an untrained but valid checkpoint, a truncated copy, and a file that blocks --out."""
    root = tmp_path_factory.mktemp("qa")
    shards = make_train_shards(root / "shards", frames=4, height=64, width=64, per_shard=4, val_every=2)
    cfg = load_fit_config(None, SMALL)
    torch.manual_seed(0)
    ckpt = root / "best.pt"
    save_checkpoint(ckpt, config=cfg.to_dict(), model=build_model(cfg.model), step=0, epoch=0,
                    batch_in_epoch=0, metrics={})
    truncated = root / "truncated.pt"
    truncated.write_bytes(ckpt.read_bytes()[:1000])
    blocker = root / "a-file"
    blocker.write_text("not a directory\n")
    images = root / "images"
    images.mkdir()
    return {"root": root, "shards": shards, "ckpt": ckpt, "truncated": truncated, "blocker": blocker}


def _one_line_error(result, *needles: str) -> str:
    """The run failed with exit 1 through click (no traceback) and its message has every needle."""
    assert result.exit_code == 1, result.output
    assert isinstance(result.exception, SystemExit), result.exception  # a ClickException, not a crash
    lines = [line for line in result.output.strip().splitlines() if line.startswith("Error:")]
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("flag", ["--csv", "--plot"])
def test_stats_csv_and_plot_into_unwritable_place(world, flag):
    shard_dir, bad = str(world["shards"]), world["blocker"] / "x"
    result = CliRunner().invoke(pipeline_main, ["stats", shard_dir, flag, str(bad / "out.png")])
    _one_line_error(result, str(world["blocker"]), "cannot write")
    assert world["blocker"].read_text() == "not a directory\n"


def test_inspect_png_into_unwritable_place(world):
    shard = str(world["shards"] / "shard-00000.h5")
    result = CliRunner().invoke(pipeline_main, ["inspect", shard, "--frame", "0", "--png",
                                                str(world["blocker"] / "f.png")])
    _one_line_error(result, str(world["blocker"]), "cannot write")


def test_train_predict_out_unwritable(world):
    bad = world["blocker"] / "sub"
    result = CliRunner().invoke(train_main, ["predict", str(world["ckpt"]), str(world["root"] / "images"),
                                             "--out", str(bad), "--device", "cpu"])
    _one_line_error(result, str(bad), "Not a directory")


def test_train_eval_out_unwritable(world):
    bad = world["blocker"] / "sub"
    result = CliRunner().invoke(train_main, ["eval", str(world["ckpt"]), "--shards", str(world["shards"]),
                                             "--split", "val", "--device", "cpu", "--out", str(bad / "r.json")])
    _one_line_error(result, str(world["blocker"]), "Not a directory")


def test_fit_out_unwritable(world):
    args = ["fit", "--out", str(world["blocker"] / "run"), "--no-progress", "--set",
            f"data.shards={world['shards']}", "--set", "data.batch_size=1", "--set", "run.max_steps=1"]
    for override in SMALL:
        args += ["--set", override]
    _one_line_error(CliRunner().invoke(train_main, args), str(world["blocker"]), "Not a directory")


def test_truncated_checkpoint_message_is_short(world):
    result = CliRunner().invoke(train_main, ["eval", str(world["truncated"]), "--shards", str(world["shards"])])
    line = _one_line_error(result, str(world["truncated"]), "unreadable checkpoint")
    # torch appends several sentences of advice ("This is an internal miniz error. ..."); keep the first.
    # Measure the message, not the user's path: the temporary folder may be any length.
    message = line.replace(str(world["truncated"]), "<path>")
    assert "miniz" not in message and len(message) < 180, message


def test_a_text_file_as_checkpoint_message_is_short(world):
    garbage = world["root"] / "garbage.pt"
    garbage.write_text("garbage\n")
    result = CliRunner().invoke(train_main, ["eval", str(garbage), "--shards", str(world["shards"])])
    line = _one_line_error(result, str(garbage), "unreadable checkpoint")
    assert "PyTorch 2.6" not in line, line
