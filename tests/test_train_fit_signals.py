"""Issue 31 smaller items for `qseg-train fit`: SIGTERM (Slurm's first signal) ends the run in one line
and removes its `.lock`; a stereonet training run's --out is named as such.  Real processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from tests._train_helpers import fast_overrides, make_train_shards, set_args
from tests.test_pipeline_labelling import REPO
from tests.test_pipeline_labelling_faults import leftovers
from train.cli import main


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    return make_train_shards(tmp_path_factory.mktemp("shards"), frames=10, height=64, width=64, val_every=5)


@pytest.mark.slow
def test_sigterm_is_one_line_and_removes_the_lock(shards, tmp_path):
    # Main: exit -15, nothing said, and .lock left in --out.
    out = tmp_path / "run"
    args = ["fit", *set_args(fast_overrides(shards, run__epochs=100000)), "--out", str(out), "--no-progress"]
    proc = subprocess.Popen([sys.executable, "-m", "train.cli", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.monotonic() + 120
        while not (out / "last.pt").exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint in 120 s"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    lines = [line for line in err.strip().splitlines() if not line.startswith(("epoch ", "warning: "))]
    assert lines == [f"fit: terminated (SIGTERM); {out / 'last.pt'} is kept, --resume continues from it"], err
    assert leftovers(out) == []  # no .lock, no temporary checkpoint


def test_a_stereonet_runs_out_is_named_as_such(shards, tmp_path):
    # Main: "last.pt exists: pass --resume to continue it" (and --resume: "not a qseg-train checkpoint").
    out = tmp_path / "stereo"
    out.mkdir()
    for name in ("last.pt", "stereonet.pt", "loss.csv"):
        (out / name).write_bytes(b"x")
    for extra in ([], ["--resume"]):
        result = CliRunner().invoke(main, ["fit", *set_args(fast_overrides(shards, run__max_steps=1)), "--out",
                                           str(out), "--no-progress", *extra])
        assert result.exit_code == 1, result.output
        assert result.output.strip() == (f"Error: {out}: holds a stereonet training run (loss.csv, stereonet.pt), "
                                         "not a qseg-train fit run; choose another --out")
    assert sorted(p.name for p in out.iterdir()) == ["last.pt", "loss.csv", "stereonet.pt"]
