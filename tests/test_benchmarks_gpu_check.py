"""benchmarks/gpu_check.py runs end to end on CPU at a tiny size, so the GPU check cannot rot."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import gpu_check  # noqa: E402


@pytest.mark.slow
def test_gpu_check_tiny_on_cpu(tmp_path):
    out = tmp_path / "gpu.json"
    report = gpu_check.main(["--device", "cpu", "--tiny", "--out", str(out)])
    stored = json.loads(out.read_text())
    assert stored["mode"] == "tiny" and stored["amp"] is False and stored["device"] == "cpu"
    keys = {(r["arch"], r["batch"], r["call"]) for r in stored["models"]}
    assert keys == {(a, b, c) for a in ("sparse", "dense", "dense-lite") for b in (1, 2)
                    for c in ("inference", "train_step")}
    assert all(r["frames_per_s"] > 0 and r["ms_per_batch"] > 0 for r in stored["models"])
    assert stored["stereonet"]["pairs_per_s"] > 0 and stored["stereonet"]["size"] == "160x96"
    assert stored["labels"]["frames"] == 2 and stored["labels"]["frames_per_s"] > 0
    table = out.with_suffix(".md").read_text()
    assert "| dense-lite | 2 |" in table and "labels --depth stereonet" in table
    assert report["models"] == stored["models"]


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message shown without CUDA")
def test_gpu_check_without_cuda_says_so(tmp_path):
    with pytest.raises(SystemExit, match="no CUDA device here"):
        gpu_check.main(["--out", str(tmp_path / "x.json")])
