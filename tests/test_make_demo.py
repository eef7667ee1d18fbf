"""`make demo` end to end at a tiny size, through the Makefile, as a newcomer runs it.

Checks every artifact the demo promises: the scenes, the stereo checkpoint, both shard sets (and
that they verify), the statistics, the label-noise comparison, both trained models, the four
evaluation tables, the figures and REPORT.md; then that a second `make demo` has nothing to do, and
that the quality gates flag the tiny run's 2-step stereo network (a broken reference).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from pipeline.shards.store import read_index
from pipeline.depth.checkpoint import load_model
from pipeline.shard_tools.verify import verify_paths
from train.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[1]
TINY = [
    "DEMO_FRAMES=16", "DEMO_DRIVES=4", "DEMO_SIZE=256x128",
    "DEMO_STEREONET_ARGS=--steps 2 --crop 128x64 --batch-size 2",
    "DEMO_TRAIN_STEPS=2",
    "DEMO_TRAIN_ARGS=--set data.batch_size=2 --set data.num_workers=0 --set run.epochs=1",
    "DEMO_EVAL_ARGS=--max-frames 2",
]


def _make(out: Path, *extra: str, gates: str = "warn") -> subprocess.CompletedProcess:
    # gates=warn: a 2-step stereo network is a broken reference by design, which the gates report.
    # The console scripts and python of the interpreter running the tests come first on PATH, so the
    # demo exercises the code under test, not whatever qseg happens to be installed elsewhere.
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    return subprocess.run(["make", "--no-print-directory", *extra, "demo", f"DEMO_OUT={out}",
                           f"PYTHON={sys.executable}", *TINY, f"DEMO_GATES={gates}"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=1500)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")
def test_make_demo_tiny(tmp_path):
    out = tmp_path / "demo"
    run = _make(out)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]

    assert (out / "scenes" / ".complete").exists()
    model, _ = load_model(out / "stereonet" / "stereonet.pt")
    assert sum(p.numel() for p in model.parameters()) > 0
    for name in ("shards-stereonet", "shards-gt"):
        index = read_index(out / name)
        assert index["num_frames"] == 16, name
    verified = verify_paths([out / "shards-stereonet", out / "shards-gt"])
    assert verified.frames == 32 and not verified.problems, verified.problems

    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] == 16
    assert abs(sum(stats["level_area_fraction"].values()) - 1) < 1e-9
    noise = json.loads((out / "label-noise.json").read_text())
    assert noise["frames"] == 16 and set(noise["iou"]) == {"ground", "close", "middle", "far"}
    for backend in ("stereonet", "sgbm"):
        depth = json.loads((out / f"{backend}-eval.json").read_text())
        assert depth["summary"]["frames"] > 0 and depth["summary"]["epe"] >= 0

    for arch in ("sparse", "dense"):
        ckpt = load_checkpoint(out / f"train-{arch}" / "last.pt")
        assert ckpt.step == 2
        for suffix in ("", "-oracle", "-gt"):
            report = json.loads((out / f"eval-{arch}{suffix}.json").read_text())
            assert report["arch"] == arch
            assert {"table1", "table2", "table3", "table4"} <= set(report)
            assert abs(sum(report["table3"]["predicted_percent"]) - 100) < 1e-6

    pngs = sorted((out / "figures").glob("*.png"))
    assert len(pngs) == 4  # levels + comparison for two test frames
    for png in [*pngs, out / "stats.png"]:
        image = cv2.imread(str(png))
        assert image is not None and image.shape[0] > 100 and image.shape[1] > 100, png

    report = (out / "REPORT.md").read_text()
    for heading in ("Table I", "Table II", "Table III", "Table IV", "Label noise", "Stereo depth"):
        assert heading in report, heading
    for png in pngs:
        assert f"figures/{png.name}" in report

    # The broken reference is loud: the report opens with the warning, the gate record says so ...
    assert report.splitlines()[2].startswith("> **WARNING: the depth reference looks broken"), report[:500]
    gates = json.loads((out / "quality-gates.json").read_text())
    assert gates["passed"] is False and gates["on_failure"] == "warn"

    # Every step is a file target: a second run finds nothing to do.
    again = _make(out, "--question")
    assert again.returncode == 0, again.stdout[-2000:]

    # ... and without DEMO_GATES=warn `make demo` fails (only the gate step runs again).
    (out / "quality-gates.json").unlink()
    strict = _make(out, gates="fail")
    assert strict.returncode != 0 and "quality gate(s) failed" in strict.stderr, strict.stderr[-2000:]
    assert not (out / "quality-gates.json").exists()
