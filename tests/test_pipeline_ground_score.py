"""`qseg-pipeline ground-score`: a synthetic stereo 2015 run scored against semantic maps made from
its own truth (so the answer is known), the crop mapped back, and one-line errors for bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from labels.ground_score import ground_counts, human_road_from_mask, human_road_from_semantic
from labels.quadtree import decode_quadtree
from pipeline.cli import main
from pipeline.shard_tools.ground_score import stored_geometry, human_on_grid, score_runs
from pipeline.shards.store import ShardReader
from pipeline.synth import SynthConfig, load_truth, write_synth

# 330x100 crops to 328x96 with 4 levels (8 px cells): x0 = 1, y0 = 4, so an unmapped crop shows.
W0, H0, X0, Y0, W, H = 330, 100, 1, 4, 328, 96
ROAD, SIDEWALK, CAR, SKY = 7, 8, 26, 23


def _write(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), array)


def _semantic_from_truth(truth: np.ndarray) -> np.ndarray:
    """synth truth (0 road, 1 obstacle, 2 sky) -> Cityscapes ids; road in the lowest 12 rows of the
    left 60 columns becomes sidewalk, and the top row unlabelled."""
    sem = np.where(truth == 0, ROAD, np.where(truth == 2, SKY, CAR)).astype(np.uint8)
    corner = sem[H0 - 12:, :60]
    corner[corner == ROAD] = SIDEWALK
    sem[0] = 0
    return sem


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 4-frame gt run; frames 0, 1 get semantic maps, 2 a road mask, 3 nothing."""
    base = tmp_path_factory.mktemp("ground-score")
    root = base / "kitti"
    write_synth(root, SynthConfig(frames=4, layout="stereo2015", width=W0, height=H0, seed=3), progress=False)
    out = base / "gt"
    res = CliRunner().invoke(main, ["labels", str(root), "--out", str(out), "--depth", "gt", "--no-progress",
                                    "--num-levels", "4"])
    assert res.exit_code == 0, res.output
    sem_root = base / "data_semantics"
    truths = {i: load_truth(root, f"stereo2015_training_{i:06d}")[1] for i in range(4)}
    for i in (0, 1):
        _write(sem_root / "training" / "semantic" / f"{i:06d}_10.png", _semantic_from_truth(truths[i]))
    mask = np.where(truths[2] == 0, 1, 0).astype(np.uint8)
    mask[:, :5] = 255
    _write(sem_root / "training" / "road_mask" / f"{2:06d}_10.png", mask)
    return {"root": root, "out": out, "sem": sem_root, "truths": truths, "base": base}


def _stored(out: Path, i: int) -> tuple[np.ndarray, np.ndarray, dict]:
    with ShardReader(next(out.glob("shard-*.h5"))) as reader:
        row = reader.frame_ids.index(f"stereo2015_training_{i:06d}")
        label = reader.read_label(row)
        return label, decode_quadtree(reader.read_levels(row), *label.shape), reader.read_meta(row)


def test_the_crop_is_mapped_back_exactly(run):
    label, _, meta = _stored(run["out"], 0)
    assert label.shape == (H, W) and list(meta["crop"]) == [X0, Y0, W, H]
    geometry = stored_geometry(meta, label.shape)
    assert not geometry.resized
    # a map whose value is its column (mod 256) and row: the cropped map starts at (Y0, X0)
    cols = np.tile(np.arange(W0, dtype=np.uint8), (H0, 1))
    assert np.array_equal(geometry.per_pixel(cols)[0, :3], [X0, X0 + 1, X0 + 2])
    # a semantic map pasted from the run's own label map agrees exactly: ground -> road, else car
    pasted = np.zeros((H0, W0), np.uint8)
    pasted[Y0:Y0 + H, X0:X0 + W] = np.where(label == 0, ROAD, np.where(label == 255, 0, CAR))
    c = ground_counts(label, human_on_grid(pasted, "semantic", geometry))
    assert (c.iou, c.recall, c.precision, c.ignored) == (1.0, 1.0, 1.0, 0)
    shifted = ground_counts(label, human_on_grid(np.roll(pasted, 1, axis=1), "semantic", geometry))
    assert shifted.iou < 1.0  # one column off is seen


def test_a_resized_frame_gets_the_map_resized_the_same_way():
    # `labels --resize 160x48` stores crop = the whole image and a 160x48 map: nearest neighbour
    meta = {"frame_id": "f", "crop": np.array([0, 0, W0, H0]), "orig_size": np.array([W0, H0])}
    geometry = stored_geometry(meta, (48, 160))
    assert geometry.resized
    sem = np.full((H0, W0), CAR, np.uint8)
    sem[50:, :] = ROAD
    human = human_on_grid(sem, "semantic", geometry)
    expected = cv2.resize(sem, (160, 48), interpolation=cv2.INTER_NEAREST) == ROAD
    assert human.road.shape == (48, 160) and np.array_equal(human.road, expected)


def test_run_scores_equal_a_hand_crop_of_the_truth(run):
    result = score_runs([run["out"]], run["sem"])
    assert [f.frame_id for f in result.frames] == [f"stereo2015_training_{i:06d}" for i in range(3)]
    assert result.unmatched == ["stereo2015_training_000003"]
    for i, frame in enumerate(result.frames):
        label, leaves, _ = _stored(run["out"], i)
        truth = run["truths"][i][Y0:Y0 + H, X0:X0 + W]  # the crop, by hand
        if i < 2:
            human = human_road_from_semantic(_semantic_from_truth(run["truths"][i])[Y0:Y0 + H, X0:X0 + W])
            assert frame.human.kind == "semantic" and human.sidewalk.any()
        else:
            mask = np.where(run["truths"][i] == 0, 1, 0).astype(np.uint8)
            mask[:, :5] = 255
            human = human_road_from_mask(mask[Y0:Y0 + H, X0:X0 + W])
            assert frame.human.kind == "road_mask" and frame.pixels.road_only
        assert frame.pixels == ground_counts(label, human) and frame.leaves == ground_counts(leaves, human)
        # by hand: the truth's road, less the sidewalk corner and the unlabelled top row (semantic
        # maps) or the 5 unlabelled columns (road mask), cropped at (Y0, X0)
        road, labelled, walk = truth == 0, np.ones((H0, W0), bool), np.zeros((H0, W0), bool)
        if i < 2:
            walk[H0 - 12:, :60] = run["truths"][i][H0 - 12:, :60] == 0
            labelled[0] = False
        else:
            labelled[:, :5] = False
        road = road & ~walk[Y0:Y0 + H, X0:X0 + W]
        scored = (label != 255) & labelled[Y0:Y0 + H, X0:X0 + W]
        ground = (label == 0) & scored
        tp = np.count_nonzero(ground & road)
        assert frame.pixels.iou == pytest.approx(tp / np.count_nonzero((ground | road) & scored))
        assert frame.pixels.recall == pytest.approx(tp / np.count_nonzero(road & scored))
        assert frame.pixels.precision == pytest.approx(tp / np.count_nonzero(ground))
        if i < 2:
            walk = walk[Y0:Y0 + H, X0:X0 + W] & scored
            assert frame.pixels.sidewalk_share == pytest.approx(np.count_nonzero(walk & ground) / np.count_nonzero(walk))
        # gt labels on exact synthetic depth: ground is (nearly) the truth's road
        assert frame.leaves.recall > 0.9


def _invoke(*args: str):
    return CliRunner().invoke(main, ["ground-score", *map(str, args)])


def test_cli_table_and_json(run):
    res = _invoke(run["out"], "--semantic", run["sem"])
    assert res.exit_code == 0, res.output
    assert "3 frames scored" in res.output and "1 without a human map" in res.output
    lines = res.output.splitlines()
    mask_rows = [ln for ln in lines if ln.startswith("| stereo2015_training_000002 | road_mask |")]
    assert len(mask_rows) == 2 and all("*" in ln for ln in mask_rows)  # leaves and pixels, IoU flagged
    assert sum(ln.startswith("| **mean** |") for ln in lines) == 2
    doc = json.loads(_invoke(run["out"], "--semantic", run["sem"], "--json").output)
    result = score_runs([run["out"]], run["sem"])
    assert doc["frames_scored"] == 3 and doc["frames_without_human_map"] == ["stereo2015_training_000003"]
    assert doc["frames"][0]["leaves"]["iou"] == pytest.approx(result.frames[0].leaves.iou)
    assert doc["mean"]["pixels"]["iou"] == pytest.approx((result.frames[0].pixels.iou + result.frames[1].pixels.iou) / 2)
    assert doc["frames"][2]["leaves"]["sidewalk_as_ground"] is None  # a road mask has no sidewalk: null, not NaN


def test_cli_plot(run, tmp_path):
    png = tmp_path / "ground.png"
    res = _invoke(run["out"], "--semantic", run["sem"], "--plot", png)
    assert res.exit_code == 0, res.output
    image = cv2.imread(str(png))
    # 3 frames x 3 panels of (H + 22 title) x W, 8 px apart and around
    assert image.shape == (3 * (H + 22) + 4 * 8, 3 * W + 4 * 8, 3)


def test_two_runs_are_scored_together_but_not_the_same_frame_twice(run):
    res = _invoke(run["out"], run["out"], "--semantic", run["sem"])
    assert res.exit_code == 1 and "is in both" in res.output and len(res.output.strip().splitlines()) == 1


def _one_line_error(res, *words: str) -> None:
    assert res.exit_code != 0 and "Traceback" not in res.output, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), res.output
    assert all(w in lines[0] for w in words), lines[0]


def test_missing_semantic_folder(run, tmp_path):
    _one_line_error(_invoke(run["out"], "--semantic", tmp_path / "nowhere"), "nowhere", "no such folder")
    _one_line_error(_invoke(run["out"], "--semantic", tmp_path), "training/semantic/")


def test_semantic_map_of_the_wrong_size(run, tmp_path):
    bad = tmp_path / "sem"
    _write(bad / "training" / "semantic" / "000001_10.png", np.full((H0, W0 - 10), ROAD, np.uint8))
    _one_line_error(_invoke(run["out"], "--semantic", bad), "000001_10.png", f"{W0 - 10}x{H0}", f"{W0}x{H0}")


def test_no_frame_matching(run, tmp_path):
    other = tmp_path / "sem"
    _write(other / "training" / "semantic" / "000099_10.png", np.full((H0, W0), ROAD, np.uint8))
    _one_line_error(_invoke(run["out"], "--semantic", other), "no frame", "4 frames")
