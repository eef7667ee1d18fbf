"""`qseg-pipeline stats` on shards written by the ShardWriter, against brute-force counts."""

import json
import shutil

import cv2
import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from _shards_helpers import LEVELS, brute_force_counts, write_shards
from pipeline.cli import main
from pipeline.shard_tools.stats import PLOT_PANEL, load_frames, summarize


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    out = tmp_path_factory.mktemp("shards")
    labels = write_shards(out, frames_per_shard=(3, 2, 2))
    return out, labels


def _brute(labels):
    counts = [brute_force_counts(lab) for lab in labels]
    classes = np.sum([c[0] for c in counts], axis=0).astype(np.float64)
    nodes = np.mean([c[1] for c in counts], axis=0)
    leaves = np.mean([c[2] for c in counts], axis=0)
    area = np.sum([c[3] for c in counts], axis=0) / classes.sum()
    return classes, nodes, leaves, area


def _run(*args):
    result = CliRunner().invoke(main, ["stats", *map(str, args)])
    return result


def test_json_equals_brute_force_over_the_dense_maps(shards):
    out, labels = shards
    result = _run(out, "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    classes, nodes, leaves, area = _brute(labels)
    assert doc["frames"] == len(labels)
    names = ["ground", "close", "middle", "far"]
    for j, name in enumerate(names):
        assert abs(doc["class_fraction"][name] - classes[j] / classes[:4].sum()) < 1e-9
    assert abs(doc["ignore_fraction"] - classes[4] / classes.sum()) < 1e-9
    levels = [f"Q{k}" for k in range(LEVELS - 1, -1, -1)]
    assert list(doc["level_area_fraction"]) == levels
    np.testing.assert_allclose([doc["level_area_fraction"][q] for q in levels], area, rtol=0, atol=1e-9)
    np.testing.assert_allclose([doc["level_nodes"][q] for q in levels], nodes, rtol=0, atol=1e-9)
    np.testing.assert_allclose([doc["level_leaves"][q] for q in levels], leaves, rtol=0, atol=1e-9)
    assert abs(doc["pixels_per_leaf"] - classes.sum() / (leaves.sum() * len(labels))) < 1e-9
    assert abs(sum(doc["level_area_fraction"].values()) - 1.0) < 1e-12
    assert doc["skipped"] == [] and len(doc["shards"]) == 3


def test_by_split_matches_brute_force_per_split(shards):
    out, labels = shards
    doc = json.loads(_run(out, "--json", "--by", "split").stdout)
    assert doc["by"] == "split" and set(doc["groups"]) == {"train", "val"}
    for k, split in enumerate(("train", "val")):
        mine = [lab for i, lab in enumerate(labels) if i % 2 == k]  # write_shards alternates splits
        classes, nodes, leaves, area = _brute(mine)
        group = doc["groups"][split]
        assert group["frames"] == len(mine)
        assert abs(group["class_fraction"]["close"] - classes[1] / classes[:4].sum()) < 1e-9
        assert abs(sum(group["level_area_fraction"].values()) - 1.0) < 1e-12
        np.testing.assert_allclose(list(group["level_leaves"].values()), leaves, rtol=0, atol=1e-9)


def test_by_shard_and_drive_through_the_library(shards):
    out, labels = shards
    table = load_frames([out]).table
    assert len(table) == len(labels)
    by_shard = summarize(table, by="shard")
    assert list(by_shard["frames"]) == [3, 2, 2]
    by_drive = summarize(table, by="drive")
    assert set(by_drive.index) == {"d0", "d1", "d2"}
    np.testing.assert_allclose(by_drive[[c for c in by_drive if c.startswith("area_")]].sum(axis=1), 1.0)


def test_table_csv_and_plot(shards, tmp_path):
    out, _ = shards
    csv, png = tmp_path / "s.csv", tmp_path / "s.png"
    result = _run(out, "--by", "split", "--csv", csv, "--plot", png)
    assert result.exit_code == 0, result.output
    assert "7 frames in 3 shard(s)" in result.stdout and "Q5 area %" in result.stdout
    lines = csv.read_text().splitlines()
    assert lines[0].startswith("group,frames,ground") and [l.split(",")[0] for l in lines[1:]] == ["train", "val", "all"]
    img = cv2.imread(str(png))
    assert img.shape == (PLOT_PANEL[0] + 16, 2 * PLOT_PANEL[1] + 24, 3)


def test_bad_inputs_are_skipped_with_one_line_each(shards, tmp_path):
    out, labels = shards
    (tmp_path / "empty").mkdir()
    not_h5 = tmp_path / "notes.h5"
    not_h5.write_text("hello")
    truncated = tmp_path / "cut.h5"
    data = (out / "shard-00000.h5").read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    result = _run(out / "shard-00001.h5", tmp_path / "empty", not_h5, truncated, tmp_path / "missing.h5")
    assert result.exit_code == 0, result.output
    skipped = [l for l in result.stderr.splitlines() if l.startswith("skipped")]
    assert len(skipped) == 4
    assert "empty: directory holds no shard files" in skipped[0]
    assert "notes.h5" in skipped[1] and "signature" in skipped[1]
    assert "cut.h5" in skipped[2] and "truncated" in skipped[2]
    assert "missing.h5: no such file" in skipped[3]
    assert "2 frames in 1 shard(s)" in result.stdout


def test_unknown_schema_incomplete_and_nothing_usable(shards, tmp_path):
    out, _ = shards
    future = tmp_path / "future.h5"
    shutil.copy(out / "shard-00000.h5", future)
    with h5py.File(future, "r+") as f:
        f.attrs["schema_version"] = 2
    unfinished = tmp_path / "unfinished.h5"
    shutil.copy(out / "shard-00001.h5", unfinished)
    with h5py.File(unfinished, "r+") as f:
        del f.attrs["complete"]
    result = _run(future, unfinished)
    assert result.exit_code != 0
    assert "future.h5: schema_version 2 is not 1" in result.stderr
    assert "unfinished.h5: incomplete shard" in result.stderr
    assert "no usable shard among the 2 input(s)" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 3  # two skipped lines and the error
    result = _run(tmp_path / "nothing")
    assert result.exit_code != 0 and "no usable shard" in result.output
