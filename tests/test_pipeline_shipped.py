"""The stereo network that ships in the repository is the default of --depth fused|stereonet."""

from __future__ import annotations

import hashlib
import json

from click.testing import CliRunner

from pipeline.cli import main
from pipeline.depth.backends import make_backend
from pipeline.depth.shipped import SHIPPED_STEREONET
from pipeline.depth.checkpoint import read_checkpoint


def test_the_shipped_network_loads_and_records_how_it_was_made():
    payload = read_checkpoint(SHIPPED_STEREONET)
    assert "optimizer" not in payload  # exported for shipping, not for resuming
    assert payload["train_config"]["supervision"] == "sgbm" and payload["init"]  # adapted from the synthetic stage
    assert make_backend("fused").net.checkpoint == SHIPPED_STEREONET
    assert make_backend("stereonet").checkpoint == SHIPPED_STEREONET


def test_labels_needs_no_training_and_no_checkpoint(tmp_path):
    root, out = tmp_path / "root", tmp_path / "out"
    assert CliRunner().invoke(main, ["synth", str(root), "--frames", "1", "--size", "160x64"]).exit_code == 0
    res = CliRunner().invoke(main, ["labels", str(root), "--out", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    depth = json.loads((out / "index.json").read_text())["config"]["depth"]
    assert depth["backend"] == "fused"
    assert depth["stereonet"]["checkpoint_sha256"] == hashlib.sha256(SHIPPED_STEREONET.read_bytes()).hexdigest()
