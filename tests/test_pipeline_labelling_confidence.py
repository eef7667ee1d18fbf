"""The per-frame depth confidence in a labelling run: stored per frame, summed up, filtered, printed by stats."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import pytest
from click.testing import CliRunner

from labels.config import LabelConfig
from pipeline.cli import main
from pipeline.depth.backends import GtBackend
from pipeline.labelling.run import LabellingError, LabelRunConfig, run_labelling
from pipeline.shards.store import ShardReader, read_index
from pipeline.shard_tools.stats import load_frames, summarize
from tests._labels_helpers import FakeManifest

CONFIG = LabelConfig(disparity_tolerance=0.1)
LOW = {"stereo2015_training_000001": 0.1, "stereo2015_training_000003": 0.2}


class RatedBackend(GtBackend):
    """The GT depth with a made-up confidence: 0.9, or LOW's value for its frames."""

    name = "gt"

    def __call__(self, frame):
        value = LOW.get(frame.frame_id, 0.9)
        return replace(super().__call__(frame), confidence={"confidence": value, "terms": {"exposure": value}})


def _run(out, min_confidence):
    return run_labelling(FakeManifest(5), out, RatedBackend(), CONFIG,
                         LabelRunConfig(frames_per_shard=3, progress=False, min_confidence=min_confidence))


def test_frames_below_min_confidence_are_left_out_and_listed(tmp_path):
    summary = _run(tmp_path, 0.5)
    assert [f[0] for f in summary.low_confidence] == sorted(LOW)
    assert summary.as_dict()["low_confidence"] == 2 and summary.frames == 3
    with open(tmp_path / "failures.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["frame_id"] for r in rows] == sorted(LOW)
    assert all(r["reason"].startswith("LowConfidence: depth confidence 0.") for r in rows)
    index = read_index(tmp_path)
    conf = index["depth_confidence"]
    assert (conf["frames"], conf["kept"], conf["dropped"], conf["min_confidence"]) == (5, 3, 2, 0.5)
    assert conf["mean"] == pytest.approx(0.9) and conf["frames_confidence"]["stereo2015_training_000003"] == 0.2
    assert index["config"]["filter"] == {"min_confidence": 0.5}
    with ShardReader(tmp_path / "shard-00000.h5") as reader:
        assert reader.frame_ids == ["stereo2015_training_000000", "stereo2015_training_000002"]
        assert [fid for fid, _ in reader.attrs["depth_confidence"]] == [f"stereo2015_training_{i:06d}" for i in range(3)]
        assert reader.frame_table()["confidence"].tolist() == [0.9, 0.9]


def test_without_a_threshold_every_frame_is_kept_and_stats_report_the_confidence(tmp_path):
    summary = _run(tmp_path, 0.0)
    assert summary.frames == 5 and not summary.failures
    table = load_frames([tmp_path]).table
    overall = summarize(table)
    assert overall["confidence_frames"].iloc[0] == 5
    assert overall["confidence_min"].iloc[0] == pytest.approx(0.1)
    assert overall["confidence_mean"].iloc[0] == pytest.approx((0.9 * 3 + 0.1 + 0.2) / 5)
    res = CliRunner().invoke(main, ["stats", str(tmp_path), "--json"], catch_exceptions=False)
    assert res.exit_code == 0
    assert json.loads(res.output)["depth_confidence"] == {"frames": 5, "mean": pytest.approx(0.6), "min": 0.1}
    text = CliRunner().invoke(main, ["stats", str(tmp_path)], catch_exceptions=False).output
    assert "depth confidence without GT" in text


def test_min_confidence_out_of_range_is_refused():
    with pytest.raises(LabellingError, match="min_confidence"):
        LabelRunConfig(min_confidence=1.5)
    res = CliRunner().invoke(main, ["labels", ".", "--out", "x", "--depth", "gt", "--min-confidence", "-1"])
    assert res.exit_code != 0 and "min" in res.output and "Traceback" not in res.output
