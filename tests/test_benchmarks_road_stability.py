"""benchmarks/bench_road_stability.py on three synthetic frames: the frame-to-frame change of a road whose
height is known, for the road surface and the old RANSAC plane, the fallback shares, and the cache."""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

from labels.calibration import Calibration
from labels.config import LabelConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_road_stability import RoadInput, main, plane_angles, stability, track  # noqa: E402
from legacy_ransac import frame_seed  # noqa: E402

CALIB = Calibration(fx=300.0, fy=300.0, cx=80.0, cy=20.0, baseline=0.54, width=160, height=96)
CONFIG = LabelConfig(disparity_tolerance=0.1)


def road(height: float) -> RoadInput:
    """Exact depth of a level road `height` m under the camera (inf above the horizon)."""
    rows = np.arange(CALIB.height, dtype=np.float64)[:, None] - CALIB.cy
    with np.errstate(divide="ignore"):
        z = np.where(rows > 0, height * CALIB.fy / np.maximum(rows, 1e-9), np.inf)
    depth = np.broadcast_to(z, (CALIB.height, CALIB.width)).astype(np.float32)
    return RoadInput(depth, np.isfinite(depth), None, CALIB, frame_seed(f"frame_{height}"))


def test_plane_angles_read_height_pitch_and_roll():
    tilt = np.radians(2.0)
    a = plane_angles(np.array([0.0, np.cos(tilt), np.sin(tilt), -1.6]))
    assert np.isclose(a["height_cm"], 160.0) and np.isclose(a["pitch_deg"], 2.0) and np.isclose(a["roll_deg"], 0.0)


def test_a_road_that_steps_two_centimetres_up_and_down_moves_both_models_by_two():
    rows = track([road(1.65), road(1.67), road(1.65)], CONFIG)
    for model in ("surface", "ransac"):
        s = stability(rows[model])
        assert s["frames"] == 3
        assert s["height_cm"]["rms"] == pytest.approx(2.0, abs=0.1), model
        assert s["height_cm"]["max"] == pytest.approx(2.0, abs=0.1), model
        assert s["at_10m_cm"]["rms"] == pytest.approx(2.0, abs=0.1), model
        assert s["camera_height_cm"]["rms"] == pytest.approx(2.0, abs=0.1), model
        assert s["pitch_deg"]["rms"] < 0.02 and s["roll_deg"]["rms"] < 0.02, model
        assert s["sources"] == {"surface" if model == "surface" else "plane": 1.0}


def test_a_frame_without_depth_falls_back_to_the_prior_and_counts_as_a_jump():
    empty = road(1.65)
    empty = RoadInput(empty.depth, np.zeros_like(empty.valid), None, CALIB, 0)
    rows = track([road(1.60), empty, road(1.60)], CONFIG)
    for model in ("surface", "ransac"):
        s = stability(rows[model])
        assert s["sources"]["prior"] == pytest.approx(1 / 3), model
        assert s["height_cm"]["max"] == pytest.approx(5.0, abs=0.1), model  # 1.60 m -> the prior's 1.65 m


def test_main_reads_a_cache_and_writes_the_report(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    cache.mkdir()
    ids = ["drive_0000000000", "drive_0000000001", "drive_0000000002"]
    for i, (frame_id, h) in enumerate(zip(ids, (1.65, 1.66, 1.65))):
        x = road(h)
        with open(cache / f"{i:03d}.pkl", "wb") as f:
            pickle.dump({"depth": x.depth, "valid": x.valid, "sigma": np.zeros_like(x.depth), "calib": CALIB,
                         "frame_id": frame_id}, f)

    class Manifest:  # the drive's manifest: only its frame ids are read when the cache has every frame
        frame_ids = ids

    import pipeline.inputs.manifest
    monkeypatch.setattr(pipeline.inputs.manifest, "manifest_or_root", lambda root: Manifest())
    out = tmp_path / "out.json"
    main(["some-root", "--cache", str(cache), "--out", str(out)])
    report = json.loads(out.read_text())
    assert report["summary"]["surface"]["height_cm"]["rms"] == pytest.approx(1.0, abs=0.1)
    assert len(report["frames"]["ransac"]) == 3


def test_a_cache_file_of_another_frame_is_refused(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    cache.mkdir()
    x = road(1.65)
    with open(cache / "000.pkl", "wb") as f:
        pickle.dump({"depth": x.depth, "valid": x.valid, "sigma": None, "calib": CALIB, "frame_id": "other"}, f)

    class Manifest:
        frame_ids = ["drive_0000000000"]

    import pipeline.inputs.manifest
    monkeypatch.setattr(pipeline.inputs.manifest, "manifest_or_root", lambda root: Manifest())
    with pytest.raises(SystemExit, match="000.pkl: cached for another frame"):
        main(["some-root", "--cache", str(cache), "--out", str(tmp_path / "out.json")])
