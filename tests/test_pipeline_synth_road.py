"""Synthetic scenes on a curved road (`synth --road curved`): the default stays byte for byte what it
was, the truth lies on the surface the metadata records, kerbs and sidewalks are not ground."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from pipeline.inputs.kitti import load_frame, scan
from pipeline.synth import (SEM_OBSTACLE, SEM_ROAD, SEM_SKY, Road, SynthConfig, load_road, load_surface,
                            load_truth, write_synth)
from pipeline.synth.raycast import make_views
from pipeline.synth.road import sample_road
from pipeline.synth.scene import Material, drive_style, sample_scene

from _foundation_helpers import file_bytes, run_cli
from test_pipeline_synth import _warp_error

LANE, STRIP, SIDEWALK, KERB = 1, 2, 3, 4  # gt/surface values


def content_digest(root: Path) -> str:
    """sha256 over every file of a synth root: decoded pixels of PNGs, arrays of .npy, calib text,
    and gt/synth.json without qseg_version (so a version bump or a zlib build does not move it)."""
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(path.relative_to(root).as_posix().encode())
        if path.suffix in (".png", ".npy"):
            a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.suffix == ".png" else np.load(path)
            h.update(f"{a.shape}{a.dtype}".encode())
            h.update(a.tobytes())
        elif path.name == "synth.json":
            meta = json.loads(path.read_text())
            meta.pop("qseg_version")
            h.update(json.dumps(meta, sort_keys=True).encode())
        else:
            h.update(path.read_bytes())
    return h.hexdigest()


# Digests of what the renderer wrote before the road option existed (measured on that code).
FLAT_DIGESTS = {
    ("raw", 160, 64, 7, 2, 2): "b4dd35cebe675f5549d3b328031d3d5172d50cbd3dea55f37024c327424818a6",
    ("stereo2015", 128, 48, 5, 1, 0): "78e0594de94c32b43227db3b4a9b8658146c00d2518bed8ad57c78ef59f0d748",
}


@pytest.mark.parametrize("key", list(FLAT_DIGESTS), ids=[k[0] for k in FLAT_DIGESTS])
def test_the_default_road_writes_what_it_wrote_before(tmp_path, key):
    layout, width, height, seed, frames, drives = key
    args = ["--frames", frames, "--layout", layout, "--size", f"{width}x{height}", "--seed", seed, "--drives", drives]
    assert run_cli("synth", tmp_path / "default", *args).exit_code == 0
    assert content_digest(tmp_path / "default") == FLAT_DIGESTS[key]
    assert run_cli("synth", tmp_path / "flat", *args, "--road", "flat").exit_code == 0
    assert file_bytes(tmp_path / "flat") == file_bytes(tmp_path / "default")
    assert not (tmp_path / "flat" / "gt" / "surface").exists()
    assert "road" not in (tmp_path / "flat" / "gt" / "synth.json").read_text()


@pytest.fixture(scope="module")
def level_root(tmp_path_factory):
    """Curved roads seen by a level camera (no attitude jitter): world = camera axes, y flipped."""
    root = tmp_path_factory.mktemp("road") / "level"
    write_synth(root, SynthConfig(frames=4, layout="stereo2015", width=480, height=144, seed=4, road="curved",
                                  pitch_std_deg=0, roll_std_deg=0, yaw_std_deg=0), progress=False)
    return root


@pytest.fixture(scope="module")
def jitter_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("road") / "jitter"
    assert run_cli("synth", root, "--road", "curved", "--frames", 3, "--layout", "raw", "--size", "320x96",
                   "--seed", 3).exit_code == 0
    return root


def _world_points(root: Path, rec, depth: np.ndarray, camera_height: float = 1.65) -> np.ndarray:
    """(H, W, 3) world points of the truth depth, through the frame's recorded camera attitude."""
    calib = load_frame(root, rec).calib
    meta = next(f for f in json.loads((root / "gt" / "synth.json").read_text())["frames"]
                if f["frame_id"] == rec.frame_id)
    attitude = SimpleNamespace(**{k: math.radians(meta[f"{k}_deg"]) for k in ("pitch", "roll", "yaw")})
    view, _ = make_views(attitude, calib, camera_height)
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = np.where(np.isfinite(depth), depth, 0).astype(np.float64)
    cam = np.stack([(u - calib.cx) / calib.fx * z, (v - calib.cy) / calib.fy * z, z], axis=-1)
    return cam @ view.rotation.T + view.origin


@pytest.mark.parametrize("which", ["level", "jitter"])
def test_truth_depth_lies_on_the_recorded_surface(which, level_root, jitter_root):
    root = level_root if which == "level" else jitter_root
    counts = np.zeros(5, int)
    for rec in scan(root)[0]:
        depth, semantic = load_truth(root, rec.frame_id)
        surface, road = load_surface(root, rec.frame_id), load_road(root, rec.frame_id)
        assert isinstance(road, Road) and road.height(0.0, 0.0) == 0  # the rig stands on the road
        p = _world_points(root, rec, depth)
        near = np.isfinite(depth) & (depth < 80)
        flat = (surface == LANE) | (surface == STRIP) | (surface == SIDEWALK)
        gap = np.abs(p[..., 1] - road.height(p[..., 0], p[..., 2]))
        assert gap[flat & near].max() < 2e-3, (rec.frame_id, gap[flat & near].max())
        kerb = surface == KERB
        if kerb.any():  # on a kerb line, between the road's edge and the sidewalk's top
            x, y, z = p[..., 0][kerb], p[..., 1][kerb], p[..., 2][kerb]
            line = np.where(x < 0, -road.edge_left, road.edge_right)
            assert np.abs(x - line).max() < 2e-3
            low = road.profile(z) + road.camber(line)
            step = np.where(x < 0, road.kerb_left, road.kerb_right)
            assert (y > low - 2e-3).all() and (y < low + step + 2e-3).all()
        assert road.is_road(p[..., 0][surface == LANE]).all() and not road.is_road(p[..., 0][surface == SIDEWALK]).any()
        counts += np.bincount(surface[near].ravel(), minlength=5)
    assert (counts[1:] > 50).all(), counts  # every part of the road was seen (and checked)


def test_the_plane_no_longer_fits_the_road(level_root):
    """The flat road's height test (test_pipeline_synth) must fail here: the road is not Y = 0."""
    worst = 0.0
    for rec in scan(level_root)[0]:
        depth, semantic = load_truth(level_root, rec.frame_id)
        p = _world_points(level_root, rec, depth)
        road = (semantic == SEM_ROAD) & (depth < 60)
        worst = max(worst, float(np.abs(p[..., 1][road]).max()))
    assert worst > 0.1, worst


def test_kerbs_and_sidewalks_are_obstacles_the_road_is_ground(level_root, jitter_root):
    for root in (level_root, jitter_root):
        for rec in scan(root)[0]:
            depth, semantic = load_truth(root, rec.frame_id)
            surface = load_surface(root, rec.frame_id)
            np.testing.assert_array_equal(semantic == SEM_ROAD, (surface == LANE) | (surface == STRIP))
            assert (semantic[(surface == SIDEWALK) | (surface == KERB)] == SEM_OBSTACLE).all()
            assert np.isinf(depth[semantic == SEM_SKY]).all() and np.isfinite(depth[semantic != SEM_SKY]).all()


def test_warp_by_gt_disparity_reproduces_left_on_curved_roads(level_root):
    rng = np.random.default_rng(0)
    for rec in scan(level_root)[0]:
        frame = load_frame(level_root, rec)
        gt = frame.gt_disparity
        valid = gt > 0
        err_gt = _warp_error(frame, gt, valid)
        err_other = min(_warp_error(frame, np.zeros_like(gt), valid),
                        _warp_error(frame, rng.uniform(0, gt.max(), gt.shape), valid))
        assert err_gt < 0.35 * err_other, (rec.frame_id, err_gt, err_other)


def test_same_seed_same_bytes_and_the_road_is_recorded(tmp_path, jitter_root):
    args = ["--road", "curved", "--frames", 3, "--layout", "raw", "--size", "320x96"]
    assert run_cli("synth", tmp_path / "again", *args, "--seed", 3).exit_code == 0
    assert run_cli("synth", tmp_path / "other", *args, "--seed", 4).exit_code == 0
    assert run_cli("synth", tmp_path / "flat", *args[2:], "--seed", 3).exit_code == 0
    a, b, c = file_bytes(jitter_root), file_bytes(tmp_path / "again"), file_bytes(tmp_path / "other")
    assert a == b
    assert a.keys() == c.keys() and any(a[k] != c[k] for k in a if k.endswith(".png"))
    flat = file_bytes(tmp_path / "flat")
    assert any(a[k] != flat[k] for k in flat if "image_02" in k)
    meta = json.loads(a["gt/synth.json"])
    assert meta["config"]["road"] == "curved" and "road" not in json.loads(flat["gt/synth.json"])["config"]
    for frame in meta["frames"]:
        r = frame["road"]
        assert 0.02 <= r["cross_slope"] <= 0.03 and 0.02 <= abs(r["grade"]) <= 0.05
        assert 3 <= r["edge_left"] <= 6 and 3 <= r["edge_right"] <= 6
        kerbs = [r["kerb_left"], r["kerb_right"]]
        assert max(kerbs) >= 0.08 and all(k == 0 or 0.08 <= k <= 0.16 for k in kerbs)
        assert r["grade_start"] >= 5 and r["grade_length"] >= 20


def test_road_intersection_matches_marching_the_height_field():
    """The closed-form hits against a fine march along each ray, bisected at the first sign change
    of Y(t) - height(X(t), Z(t)) (a kerb's step is such a change too)."""
    road = Road(cross_slope=0.03, crown_x=0.5, grade=0.05, grade_start=6.0, grade_length=20.0,
                edge_left=3.5, edge_right=4.5, kerb_left=0.15, kerb_right=0.1, strip_left=0, strip_right=2.0)
    rng = np.random.default_rng(1)
    n = 300  # rays rising faster than the 5 % grade (dy > 0.05) never meet the road
    d = np.stack([rng.uniform(-0.8, 0.8, n), rng.uniform(-0.25, 0.08, n), np.ones(n)])
    origin = np.array([0.2, 1.65, 0.0])
    t_hit, part = road.intersect(origin, tuple(d[:, None, :]))

    def above(t):  # (n, k) bool: the ray point at t is above the surface
        p = origin[:, None, None] + t[None] * d[:, :, None]
        return p[1] > road.height(p[0], p[2])

    ts = np.cumsum(np.full(22_000, 1e-3) * 1.0002 ** np.arange(22_000))  # steps of 1 mm + 0.02 %, to 405 m
    first = np.argmin(above(np.broadcast_to(ts, (n, ts.size))), axis=1)  # first sample below the surface
    missed = above(np.broadcast_to(ts, (n, ts.size))).all(axis=1)
    lo, hi = ts[np.maximum(first - 1, 0)], ts[first]
    for _ in range(50):
        mid = (lo + hi) / 2
        up = above(mid[:, None])[:, 0]
        lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
    assert ((t_hit[0] > ts[-1]) == missed).all() and 0 < np.isinf(t_hit).sum() < n / 2  # inf: never meets it
    np.testing.assert_allclose(t_hit[0][~missed], hi[~missed], rtol=1e-6)
    assert set(np.unique(part[np.isfinite(t_hit)])) == {0, 1, 2, 3, 4}


def test_objects_stand_on_the_curved_road():
    style = drive_style(np.random.default_rng([0, 0]))
    for i in range(6):
        road = sample_road(np.random.default_rng([0, 0, i + 1, 1]), style["lane_width"])
        scene = sample_scene(np.random.default_rng([0, 0, i + 1]), style, 0.01, 0.007, 0.017, road=road)
        for box in scene.boxes:
            assert box.base <= road.height(box.x, box.z) + 1e-12
            assert box.base >= road.height(box.x, box.z) - 0.05 * 2 * box.half[2] - 0.2  # no deeper than its slope
            if box.material == Material.CAR:  # cars stay on the road, clear of the kerbs
                assert abs(box.x) + box.half[0] < road.edge(np.sign(box.x)), (i, box)
        for pole in scene.poles:
            assert pole.base <= road.height(pole.x, pole.z) + 1e-12


def test_a_bad_road_is_one_line(tmp_path):
    bad = run_cli("synth", tmp_path / "x", "--set", "synth.road=bumpy", "--frames", 1, "--size", "64x32")
    assert bad.exit_code != 0 and "bumpy" in bad.output and len(bad.output.strip().splitlines()) == 1
