"""`make labels` passes the labelling stage's own confidence threshold: the Makefile's
MIN_CONFIDENCE default and pipeline.labelling.run.KITTI_MIN_CONFIDENCE are one number written twice
(make cannot import it), so this dry run keeps them equal."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from pipeline.labelling.run import KITTI_MIN_CONFIDENCE

ROOT = Path(__file__).resolve().parents[1]


def _passed_threshold(depth: str) -> float:
    """The --min-confidence of the `qseg-pipeline labels` line `make -n labels` prints for DEPTH."""
    out = subprocess.run(["make", "-n", "--no-print-directory", "labels", "KITTI_ROOT=/data/kitti_raw",
                          f"DEPTH={depth}", "CHECKPOINT=/data/stereonet.pt"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    (value,) = re.findall(r"qseg-pipeline labels .*--min-confidence (\S+)", out)
    return float(value)


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
@pytest.mark.parametrize("depth, expected", [("fused", KITTI_MIN_CONFIDENCE), ("stereonet", KITTI_MIN_CONFIDENCE),
                                             ("sgbm", KITTI_MIN_CONFIDENCE), ("gt", 0.0)])
def test_make_labels_passes_the_stages_threshold(depth, expected):
    assert _passed_threshold(depth) == expected


# --- issue 31: what a newcomer tripped over in `make labels` -----------------------------------------

needs_make = pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")


def _make(*args: str, env: dict | None = None, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([shutil.which("make"), "--no-print-directory", "-C", str(cwd), *args],
                          capture_output=True, text=True, env=env, timeout=600)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    """A 3-frame synthetic raw root."""
    from pipeline.synth import SynthConfig, write_synth

    root = tmp_path_factory.mktemp("make-labels") / "kitti"
    write_synth(root, SynthConfig(frames=3, layout="raw", width=320, height=96, seed=0), progress=False)
    return root


@needs_make
def test_make_finds_python3_where_there_is_no_python(tmp_path):
    import os
    import sys

    assert not Path("/usr/bin/python").exists()  # else the PATH below would hold a python
    only3 = tmp_path / "bin3"
    only3.mkdir()
    (only3 / "python3").symlink_to(sys.executable)
    path = f"{only3}:/usr/bin:/bin"  # echo, sh
    found = _make("-s", "print-PYTHON", env={**os.environ, "PATH": path})
    assert found.returncode == 0 and found.stdout.strip() == "python3", found.stdout + found.stderr
    (only3 / "python").symlink_to(sys.executable)
    found = _make("-s", "print-PYTHON", env={**os.environ, "PATH": path})
    assert found.stdout.strip() == "python", found.stdout + found.stderr
    assert _make("-s", "print-PYTHON", "PYTHON=/opt/py/bin/python3.12").stdout.strip() == "/opt/py/bin/python3.12"


@needs_make
def test_make_labels_takes_a_kitti_root_with_a_space(tiny_root, tmp_path):
    spaced = shutil.copytree(tiny_root, tmp_path / "my data" / "kitti root")
    out = tmp_path / "shards"
    done = _make("labels", f"KITTI_ROOT={spaced}", f"OUT={out}", "DEPTH=gt",
                 "LABELS_ARGS=--num-levels 4 --no-progress")
    assert done.returncode == 0, done.stdout + done.stderr  # main: "KITTI_ROOT ... does not exist"
    assert "does not exist" not in done.stderr and (out / "index.json").is_file()


@needs_make
@pytest.mark.parametrize("value", ["1.5", "abc"])
def test_make_labels_checks_min_confidence_before_adapting(tiny_root, tmp_path, value):
    out = tmp_path / "shards"
    done = _make("labels", f"KITTI_ROOT={tiny_root}", f"OUT={out}", "DEPTH=fused", "ADAPT_STEPS=1",
                 f"MIN_CONFIDENCE={value}", "LABELS_ARGS=--no-progress")
    assert done.returncode != 0
    assert "min-confidence" in done.stderr.replace("_", "-") and value in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
    # failed before the adaptation started: no adaptation folder, no training
    assert not (tmp_path / "shards-stereonet-adapt").exists() and "stereonet train" not in done.stdout
    assert not out.exists()
