"""Two CPU processes with gloo through torchrun: the run finishes and both ranks hold equal weights."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests._train_helpers import fast_overrides, make_train_shards, set_args
from train.checkpoint import load_checkpoint


@pytest.mark.slow
def test_two_process_gloo_run(tmp_path):
    shards = make_train_shards(tmp_path / "shards", frames=10, height=64, width=64, val_every=5)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "train.cli", "fit", *set_args(fast_overrides(shards, run__epochs=2, run__deterministic="false")),
           "--out", str(out), "--no-progress", "--json"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["world_size"] == 2
    # 8 train frames over 2 ranks, batch 2: 2 steps per epoch
    assert summary["step"] == 4 and load_checkpoint(out / "last.pt").step == 4
    first, second = summary["rank_weight_checksums"]
    assert first == second
    assert json.loads(proc.stdout)["rank"] == 0  # only rank 0 printed its summary
    assert sorted(p.name for p in out.iterdir()) == ["best.pt", "config.json", "last.pt", "summary.json",
                                                      "train.csv", "val.csv"]
