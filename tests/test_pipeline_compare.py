"""`qseg-pipeline compare`: per-class IoU and coverage on /label pixels and painted leaves, pairing
by frame id, and the warning / refusal when the two runs were not labelled from the same data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from labels.quadtree import IGNORE, decode_quadtree
from pipeline.cli import main
from pipeline.shard_tools.compare import ClassAgreement, compare_label_dirs
from pipeline.inputs.manifest import build_manifest, write_manifest
from pipeline.shards.store import ShardReader, read_index
from pipeline.synth import SynthConfig, write_synth


def _labels(source: Path, out: Path, depth: str) -> Path:
    res = CliRunner().invoke(main, ["labels", str(source), "--out", str(out), "--depth", depth, "--no-progress",
                                    "--num-levels", "4"])
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("compare")
    root = base / "kitti"
    write_synth(root, SynthConfig(frames=4, layout="stereo2015", width=320, height=96, seed=5), progress=False)
    return {"root": root, "gt": _labels(root, base / "gt", "gt"), "sgbm": _labels(root, base / "sgbm", "sgbm")}


def test_coverage_per_class_from_a_confusion_matrix():
    # columns: reference class; rows: scored class, last row = scored ignore
    confusion = np.array([[8, 0, 0, 0], [1, 3, 0, 0], [0, 0, 0, 0], [0, 0, 0, 5], [1, 3, 0, 0]])
    agreement = ClassAgreement(confusion)
    cov = agreement.coverage_per_class
    assert cov["ground"] == pytest.approx(0.9) and cov["close"] == pytest.approx(0.5)
    assert np.isnan(cov["middle"]) and cov["far"] == 1.0
    assert agreement.coverage == pytest.approx(17 / 21)
    assert agreement.iou["close"] == pytest.approx(3 / 7)  # 3 / (4 scored close + 6 reference close - 3)


def test_a_run_against_itself_agrees_everywhere(runs):
    result = compare_label_dirs(runs["gt"], runs["gt"])
    assert result.frames == 4 and result.same_manifest
    for view in (result.pixels, result.leaves):
        assert view.coverage == 1.0 and view.miou == 1.0


def test_sgbm_against_gt_on_pixels_and_leaves(runs):
    result = compare_label_dirs(runs["sgbm"], runs["gt"])
    assert result.frames == 4 and result.same_manifest and result.only_in_a == result.only_in_b == 0
    # recompute the painted-leaf view of one frame by hand through the library
    ra, rb = ShardReader(next(runs["sgbm"].glob("shard-*.h5"))), ShardReader(next(runs["gt"].glob("shard-*.h5")))
    leaves_a = [decode_quadtree(ra.read_levels(i), 96, 320) for i in range(4)]
    leaves_b = [decode_quadtree(rb.read_levels(i), 96, 320) for i in range(4)]
    ref = np.stack(leaves_b)
    scored = np.stack(leaves_a)
    for c, name in enumerate(("ground", "close", "middle", "far")):
        in_ref = ref == c
        if in_ref.any():
            expected = float((scored[in_ref] != IGNORE).mean())
            assert result.leaves.coverage_per_class[name] == pytest.approx(expected)
    labels_b = np.stack([rb.read_label(i) for i in range(4)])
    assert result.pixels.confusion.sum() == int((labels_b != IGNORE).sum())
    assert result.leaves.confusion.sum() == int((ref != IGNORE).sum())
    ra.close()
    rb.close()


def test_cli_table_and_json(runs):
    res = CliRunner().invoke(main, ["compare", str(runs["sgbm"]), str(runs["gt"])])
    assert res.exit_code == 0, res.output
    assert "| class | IoU pixels | IoU leaves | coverage pixels | coverage leaves |" in res.output
    assert "warning" not in res.output
    res = CliRunner().invoke(main, ["compare", str(runs["sgbm"]), str(runs["gt"]), "--json"])
    data = json.loads(res.output)
    assert set(data["leaves"]) >= {"iou", "miou", "coverage", "coverage_per_class", "confusion"}
    assert data["same_manifest"] is True and set(data["coverage_per_class"]) == {"ground", "close", "middle", "far"}


def test_different_manifests_warn_in_one_line(runs, tmp_path):
    manifest = build_manifest(runs["root"])
    manifest.rows = manifest.rows.iloc[:2].reset_index(drop=True)
    write_manifest(manifest, tmp_path / "two.csv")
    two = _labels(tmp_path / "two.csv", tmp_path / "gt-two", "gt")
    assert read_index(two)["manifest_hash"] != read_index(runs["gt"])["manifest_hash"]
    res = CliRunner().invoke(main, ["compare", str(two), str(runs["gt"]), "--json"])
    assert res.exit_code == 0, res.output
    warning = res.stderr.strip().splitlines()
    assert len(warning) == 1 and "different manifests" in warning[0] and "2 only in" in warning[0]
    assert json.loads(res.stdout)["frames"] == 2


def test_same_ids_from_different_data_are_refused(runs, tmp_path):
    other = tmp_path / "other"
    write_synth(other, SynthConfig(frames=4, layout="stereo2015", width=320, height=96, seed=6), progress=False)
    gt_other = _labels(other, tmp_path / "gt-other", "gt")
    res = CliRunner().invoke(main, ["compare", str(gt_other), str(runs["gt"])])
    assert res.exit_code == 1 and "stored images differ" in res.output
    assert "Traceback" not in res.output


def test_a_flipped_byte_in_a_shard_is_one_line_naming_it(runs, tmp_path):
    # Issue 21 item 19: main raised OSError "filter returned failure" from frame_confusions.
    import shutil

    from tests._faults_helpers import flip_chunk_byte

    copy = tmp_path / "gt"
    shutil.copytree(runs["gt"], copy)
    path = copy / read_index(copy)["shards"][0]["file"]
    flip_chunk_byte(path, "label", 1)
    res = CliRunner().invoke(main, ["compare", str(copy), str(runs["sgbm"])])
    assert res.exit_code == 1 and "Traceback" not in res.output, res.output
    error = [line for line in res.output.splitlines() if line.startswith("Error:")]
    assert len(error) == 1 and str(path) in error[0] and "/label unreadable" in error[0], res.output
    assert "fletcher32" in error[0] and "verify" in error[0]
