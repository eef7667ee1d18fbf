"""stats, inspect and verify on shards that `qseg-pipeline labels` writes from the real KITTI 2015 frame."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.shard_tools.inspect_shard import figure_size
from pipeline.shards.store import ShardReader

REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "kitti2015-huyaoyu-Tutorial2020_Stereo"


@pytest.mark.slow
@pytest.mark.skipif(not REAL.is_dir(), reason=f"real KITTI sample not found at {REAL}")
def test_the_three_tools_on_the_real_frame(tmp_path):
    out = tmp_path / "shards"
    runner = CliRunner()
    result = runner.invoke(main, ["labels", str(REAL), "--out", str(out), "--depth", "gt"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(main, ["verify", str(out)])
    assert result.exit_code == 0, result.output
    assert "1 shard(s), 1 frame(s): OK" in result.stdout
    doc = json.loads(runner.invoke(main, ["stats", str(out), "--json"]).stdout)
    with ShardReader(out / "shard-00000.h5") as reader:
        label, h, w = reader.read_label(0), *reader.read_label(0).shape
        levels = len(reader.read_levels(0))
    valid = label[label != 255]
    assert doc["frames"] == 1
    assert abs(doc["class_fraction"]["ground"] - np.mean(valid == 0)) < 1e-9
    assert abs(doc["ignore_fraction"] - np.mean(label == 255)) < 1e-9
    assert abs(sum(doc["level_area_fraction"].values()) - 1) < 1e-12
    png = tmp_path / "frame.png"
    result = runner.invoke(main, ["inspect", str(out / "shard-00000.h5"), "--frame",
                                  "stereo2015_training_000005", "--png", str(png)])
    assert result.exit_code == 0, result.output
    assert cv2.imread(str(png)).shape[:2] == figure_size(h, w, levels) == (1536, 2456)
