"""The road surface (labels.road, labels.road_fit): grade changes, camber, kerbs; deterministic."""

from __future__ import annotations

import numpy as np
import pytest

from labels.calibration import Calibration
from labels.config import LabelConfig
from labels.errors import LabelConfigError
from labels.quadtree import GROUND, compile_quadtree, decode_quadtree
from labels.road import PLANE, PRIOR, SURFACE, prior_surface, surface_from_plane
from labels.road_fit import fit_road
from labels.segment import segment, segment_depth
from tests._labels_helpers import CAMERA_HEIGHT, curved_road_scene, road_scene

GT = LabelConfig(disparity_tolerance=0.1)
STEREO = LabelConfig(disparity_tolerance=1.0)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


def test_a_plane_surface_is_the_plane():
    s = surface_from_plane(GT, 1.6, 0.02, -0.01, PLANE, 10)
    x, z = np.array([-3.0, 0.0, 4.0]), np.array([5.0, 20.0, 60.0])  # 60 m: beyond the last knot
    np.testing.assert_allclose(s.road_y(x, z), 1.6 + 0.02 * z - 0.01 * x)
    n = s.plane
    assert n[1] > 0 and abs(np.linalg.norm(n[:3]) - 1) < 1e-12
    point = np.stack([x, s.road_y(x, z), z], 1)
    np.testing.assert_allclose(point @ n[:3] + n[3], 0, atol=1e-9)
    assert s.camera_height == pytest.approx(1.6)


def test_the_fit_follows_grade_camber_and_roll():
    depth, road, calib = curved_road_scene(640, 192, kerb_x=None, grade=0.02)
    valid = np.isfinite(depth)
    fit = fit_road(np.where(valid, depth, 0), valid, calib, GT)
    assert fit.source == SURFACE
    assert fit.camera_height == pytest.approx(CAMERA_HEIGHT, abs=0.03)
    assert fit.camber > 0 and abs(fit.roll - 0.005) < 0.003  # the scene's crown and roll
    z = np.where(road, depth, 0)
    s = fit.signed_height(z, calib)
    near = road & (depth < 20)  # the smoothness penalty lets the profile lag a grade change further out
    assert np.percentile(np.abs(s[near]), 95) < 0.02  # within 2 cm of the true road
    assert np.percentile(np.abs(s[road & (depth < 40)]), 95) < 0.08
    flat = surface_from_plane(GT, *_plane_terms(fit.plane), PLANE, 0)  # the best plane of the same surface
    assert np.percentile(np.abs(flat.signed_height(z, calib)[near]), 95) > 0.03


def _plane_terms(plane: np.ndarray) -> tuple[float, float, float]:
    """(height, pitch, roll) of Y = height + pitch Z + roll X for a plane (4,) n . X + d = 0."""
    nx, ny, nz, d = plane
    return -d / ny, -nz / ny, -nx / ny


@pytest.mark.parametrize("kerb_x, kerb_height", [(3.5, 0.15), (4.0, 0.10)])
def test_ground_is_the_road_not_the_sidewalk(kerb_x, kerb_height):
    # Exact depth, a crowned rising road, a kerb to a sidewalk and a facade behind it.
    depth, road, calib = curved_road_scene(640, 192, kerb_x=kerb_x, kerb_height=kerb_height, grade=0.02)
    valid = np.isfinite(depth)
    label, fit = segment_depth(np.where(valid, depth, 0), valid, calib, GT)
    leaves = decode_quadtree(compile_quadtree(label, GT.num_levels), *label.shape)
    scored = (leaves != 255) & valid  # the scene ends at 80 m: its sky is not scored
    assert iou((leaves == GROUND) & scored, road & scored) >= 0.92
    u = (np.arange(calib.width) - calib.cx) / calib.fx
    x = depth * u[None, :]
    sidewalk = valid & ~road & (depth < 15) & (x > kerb_x) & (x < kerb_x + 3)
    assert sidewalk.sum() > 5000 and (label[sidewalk] == GROUND).mean() < 0.05


def test_stereo_tolerance_keeps_a_curved_road():
    depth, road, calib = curved_road_scene(640, 192, kerb_x=None, grade=0.02)
    valid = np.isfinite(depth)
    label, _ = segment_depth(np.where(valid, depth, 0), valid, calib, STEREO)
    leaves = decode_quadtree(compile_quadtree(label, STEREO.num_levels), *label.shape)
    scored = (leaves != 255) & valid
    assert iou((leaves == GROUND) & scored, road & scored) >= 0.95


def test_the_fit_does_not_depend_on_names_order_or_a_few_missing_pixels():
    depth, road, calib = curved_road_scene(640, 192)
    valid = np.isfinite(depth)
    z = np.where(valid, depth, 0)
    a, fa = segment_depth(z, valid, calib, STEREO)
    b, fb = segment_depth(z.copy(), valid.copy(), calib, STEREO)
    assert np.array_equal(a, b) and np.array_equal(fa.coefficients(), fb.coefficients())
    rng = np.random.default_rng(1)
    dropped = valid & (rng.random(valid.shape) >= 0.01)  # 1 % of the valid pixels gone
    c, _ = segment_depth(np.where(dropped, z, 0), dropped, calib, STEREO)
    la, lc = (decode_quadtree(compile_quadtree(x, 6), *x.shape) for x in (a, c))
    assert (la == lc).mean() >= 0.99


def test_no_road_falls_back_to_the_prior():
    calib = Calibration(100.0, 100.0, 15.5, 7.5, 0.5, 32, 16)
    depth = np.full((16, 32), 8.0, np.float32)  # a wall: no point agrees with a level road
    fit = fit_road(depth, np.ones_like(depth, bool), calib, LabelConfig(min_inliers=10))
    assert fit.source == PRIOR and fit.camera_height == 1.65
    assert np.array_equal(fit.coefficients(), prior_surface(LabelConfig()).coefficients())


def test_a_flat_road_is_fitted_as_flat():
    depth, road, calib = road_scene(3, 640, 192, pitch_deg=2.0)
    valid = np.isfinite(depth)
    fit = fit_road(np.where(valid, depth, 0), valid, calib, GT)
    assert fit.source == SURFACE
    assert fit.camera_height == pytest.approx(CAMERA_HEIGHT, abs=0.01)
    assert fit.tilt_deg == pytest.approx(2.0, abs=0.1)
    assert abs(fit.camber) < 1e-3


def test_a_level_road_prefers_the_road_to_a_plane_through_the_sidewalk():
    # Half the points on a sidewalk 12 cm up: a tilted plane through both would take them all; the
    # road is the lowest surface, with nothing seen under it.
    depth, road, calib = curved_road_scene(640, 192, grade=0.0, camber=0.0, roll=0.0, kerb_x=0.5,
                                           obstacles=False)
    valid = np.isfinite(depth)
    fit = fit_road(np.where(valid, depth, 0), valid, calib, GT)
    s = fit.signed_height(np.where(road, depth, 0), calib)
    assert np.median(np.abs(s[road])) < 0.01


@pytest.mark.parametrize("bad, match", [(dict(road_knots=(5.0, 3.0, 10.0)), "road_knots"),
                                        (dict(road_knots=(5.0, 10.0)), "road_knots"),
                                        (dict(kerb_height=0.0), "kerb_height"),
                                        (dict(road_smoothness=-1.0), "road_smoothness"),
                                        (dict(max_camber=float("nan")), "max_camber")])
def test_road_config_validation(bad, match):
    with pytest.raises(LabelConfigError, match=match):
        LabelConfig(**bad)


def test_segment_takes_any_surface():
    depth, road, calib = curved_road_scene(320, 96, kerb_x=None, obstacles=False)
    valid = np.isfinite(depth)
    far = surface_from_plane(GT, 100.0, 0, 0, PRIOR, 0)  # no pixel is near this road
    assert not (segment(np.where(valid, depth, 0), valid, calib, far, GT) == GROUND).any()


def test_a_frame_gets_the_same_labels_under_another_name(tmp_path):
    # The labelling run end to end: the same pairs under other frame ids (another layout's names)
    # give the same /label maps and road surfaces (the old RANSAC drew its sample by the frame id).
    from labels.config import LabelConfig as Config
    from pipeline.depth.backends import make_backend
    from pipeline.labelling.run import LabelRunConfig, run_labelling
    from pipeline.shards.store import ShardReader
    from tests._labels_helpers import FakeManifest

    renamed = FakeManifest(3)
    renamed.rows["frame_id"] = [f"2011_09_26_drive_0001_sync_{i:010d}" for i in range(3)]
    renamed.rows["drive"] = renamed.rows["frame_id"]
    config = Config(disparity_tolerance=0.1)
    maps = []
    for name, manifest in (("a", FakeManifest(3)), ("b", renamed)):
        run_labelling(manifest, tmp_path / name, make_backend("gt"), config,
                      LabelRunConfig(frames_per_shard=4, progress=False))
        with ShardReader(tmp_path / name / "shard-00000.h5") as reader:
            maps.append([(reader.read_label(i), reader.read_meta(i)["ground_surface"]) for i in range(3)])
    for (la, sa), (lb, sb) in zip(*maps):
        assert np.array_equal(la, lb) and np.array_equal(sa, sb)
