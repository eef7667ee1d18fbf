"""benchmarks/bench_scale.py on a small scale root (two dates, so two image sizes), the cheap stages only.

The full benchmark (every stage, 1k / 10k / 43,800 frames) is for the scale root; this checks that
the machinery runs every stage it is asked for through the CLI and reports each of them.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MAKE_ROOT = REPO.parent / "shared" / "tools" / "make_kitti_scale_root.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_scale", REPO / "benchmarks" / "bench_scale.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def scale_root(tmp_path_factory) -> Path:
    if not MAKE_ROOT.is_file():
        pytest.skip(f"{MAKE_ROOT} is not there")
    root = tmp_path_factory.mktemp("scale") / "root"
    subprocess.run([sys.executable, str(MAKE_ROOT), str(root), "--dates", "2", "--drives", "2", "--frames", "2"],
                   check=True, capture_output=True)
    return root


def test_sample_roots_keep_every_drive_and_size(scale_root, tmp_path):
    bench = _bench()
    frames = bench.raw_frames(scale_root)
    assert len(frames) == 8
    sub = bench.sample_root(scale_root, frames, 4, tmp_path / "sub")
    picked = sorted(p.relative_to(sub).parts[:2] for p in sub.rglob("*.png") if "image_02" in p.parts)
    assert len(picked) == 4 and len(set(picked)) == 4  # one frame from each of the 4 drives
    assert {d for d, _ in picked} == {"2011_09_26", "2011_09_28"}
    assert all((sub / d / "calib_cam_to_cam.txt").is_file() for d, _ in picked)


@pytest.mark.slow  # about 20 s of CPU: a dozen CLI processes, one of them a labels run
def test_bench_scale_runs_the_cheap_stages_at_two_sizes(scale_root, tmp_path):
    out = tmp_path / "scale.json"
    doc = _bench().main([str(scale_root), "--sizes", "4,full", "--stages", "manifest,index,stats,verify",
                         "--depths", "sgbm", "--workers", "1", "--shard-frames", "2", "--work", str(tmp_path / "w"),
                         "--json", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(doc))
    rows = {(r["stage"], r["frames"]): r for r in doc["rows"]}
    assert set(rows) == {("manifest", 4), ("manifest", 8), ("labels sgbm w1", 4),
                         ("index", 4), ("stats", 4), ("verify", 4), ("index", 8), ("stats", 8), ("verify", 8)}
    for row in rows.values():
        assert row["ok"], row
        assert row["s_per_1000"] > 0 and row["peak_rss_mb"] > 0 and row["first_output_s"] is not None
    assert rows[("labels sgbm w1", 4)]["frames_per_s"] > 0
    proj = doc["projection"]
    assert proj["frames"] == 8 and set(proj["labels"]) == {"sgbm"}
    assert 0 < proj["labels"]["sgbm"]["array_s"] < proj["labels"]["sgbm"]["one_machine_s"]
