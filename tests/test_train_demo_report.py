"""REPORT.md lays the paper's Tables I-IV beside ours (pipeline.report.paper_figures), with each convention."""

from __future__ import annotations

import json

import pytest

from pipeline.report import paper_figures as paper
from train.demo_report import render_report
from tests._train_helpers import make_train_shards


def _report(arch: str) -> dict:
    """An eval report as `qseg-train eval --json` writes it (the fields REPORT.md reads)."""
    classes = ["ground", "close", "middle", "far"]
    percent = [[80.0 if r == c else 20.0 / 3 for c in range(4)] for r in range(4)] + [[0.0] * 4]
    return {"arch": arch, "image_size": [128, 256],
            "table1": {"iou": {c: 0.5 for c in classes}, "miou": 0.5},
            "table2": {"rows": [*classes, "other"], "cols": classes, "percent": percent, "counts": [[1] * 4] * 4 + [[0] * 4]},
            "table3": {"levels": [f"Q{lv}" for lv in range(5, -1, -1)], "predicted_percent": [50.0, 20, 10, 10, 5, 5],
                       "reference_percent": [40.0, 20, 20, 10, 5, 5]},
            "table4": {"params_m": 18.7, "gflops_per_frame": 3.25, "peak_memory_mb": 300.0,
                       "peak_memory_kind": "cpu_weights_plus_forward_rss_growth", "ms_per_frame": 50.0, "device": "cpu"}}


def test_report_shows_paper_tables_beside_ours(tmp_path):
    make_train_shards(tmp_path / "shards-stereonet", frames=4, height=64, width=64)
    for arch in ("sparse", "dense"):
        (tmp_path / f"eval-{arch}.json").write_text(json.dumps(_report(arch)))
    text = render_report(tmp_path)
    assert "| paper sparse ResNet-18 | predicted | its stereo labels | 89.9 | 65.3 | 50.1 | 65.2 | 67.6 |" in text
    assert "| paper dense ResNet-50 | predicted | its stereo labels | 90.2 | 72.1 | 60.9 | 68.8 | 73.0 |" in text
    assert "| close | 80.0 | 80.0 | 90.18 | 88.38 | 91.09 | 91.22 |" in text  # Table II diagonal
    assert "| paper sparse ResNet-18 predicted | 42.6 | 18.4 | 13.6 | 9.9 | 8.1 | 7.5 |" in text
    assert "| paper sparse ResNet-50 predicted | 49.6 | 20.4 | 13.5 | 8.8 | 5.2 | 2.6 |" in text
    assert "| sparse ResNet-18 (this run) | 18.70 | 3.25 | 256x128 |" in text  # Table IV, our size stated
    assert "| paper dense ResNet-18 | 27.4 | 24 (convention not stated) | not stated | 0.78 GB |" in text
    assert "2 FLOPs per multiply-add" in text and "1216x352" not in text


def test_paper_table3_as_fractions():
    assert sum(paper.table3_leaf_area("resnet50")) == pytest.approx(1.0)
    assert paper.table3_leaf_area("resnet18")[0] == pytest.approx(42.6 / 100.1)
    with pytest.raises(KeyError, match="dense-lite"):
        paper.method_key("dense-lite", "resnet18")
