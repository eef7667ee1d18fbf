"""`qseg-pipeline inspect`: the structure print and the frame picture (size and colours)."""

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from _shards_helpers import HEIGHT, LEVELS, WIDTH, write_shards
from pipeline.cli import main
from pipeline.base.draw import CLASS_COLORS, IGNORE_COLOR, MIXED_COLOR, quadtree_border_mask
from pipeline.shard_tools.inspect_shard import figure_size, panel_origin
from pipeline.shards.store import ShardReader


@pytest.fixture(scope="module")
def shard(tmp_path_factory):
    out = tmp_path_factory.mktemp("shards")
    labels = write_shards(out, frames_per_shard=(3,))
    return out / "shard-00000.h5", labels


def _run(*args):
    return CliRunner().invoke(main, ["inspect", *map(str, args)])


def test_structure_print(shard):
    path, _ = shard
    result = _run(path)
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "schema_version: 1" in out and '"close_m": 10.0' in out  # the config, decoded
    assert "groups: /, quadtree, quadtree/q0" in out
    assert "label" in out and f"(3, {HEIGHT}, {WIDTH})" in out and "gzip(3)+shuffle+fletcher32" in out
    assert "frame_0002  drive=d2  split=train" in out
    doc = json.loads(_run(path, "--json").stdout)
    assert [f["frame_id"] for f in doc["frames"]] == ["frame_0000", "frame_0001", "frame_0002"]
    image = next(d for d in doc["datasets"] if d["name"] == "image")
    assert image["shape"] == [3, HEIGHT, WIDTH, 3] and image["dtype"] == "uint8"
    assert doc["attrs"]["config"]["labels"]["middle_m"] == 20.0


@pytest.mark.parametrize("scale", [1, 3])
def test_png_has_the_documented_size_and_the_class_colours(shard, tmp_path, scale):
    path, labels = shard
    png = tmp_path / "f.png"
    result = _run(path, "--frame", "frame_0001", "--png", png, "--scale", scale)
    assert result.exit_code == 0, result.output
    rgb = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB)
    assert rgb.shape[:2] == figure_size(HEIGHT, WIDTH, LEVELS, scale)
    if scale == 1:
        assert rgb.shape[:2] == (4 * (HEIGHT + 22) + 5 * 8, 2 * WIDTH + 3 * 8)
    label = np.repeat(np.repeat(labels[1], scale, 0), scale, 1)
    with ShardReader(path) as reader:
        levels = reader.read_levels(1)
        image = reader.read_image(1)
    # panel 0 is the input image, exactly
    y, x = panel_origin(0, HEIGHT, WIDTH, scale)
    assert np.array_equal(rgb[y:y + HEIGHT * scale, x:x + WIDTH * scale],
                          np.repeat(np.repeat(image, scale, 0), scale, 1))
    # panel 1 is the reference map: class colours wherever no cell border is drawn
    y, x = panel_origin(1, HEIGHT, WIDTH, scale)
    ref = rgb[y:y + HEIGHT * scale, x:x + WIDTH * scale]
    off_border = ~quadtree_border_mask(levels, HEIGHT, WIDTH, scale)
    assert off_border.mean() > 0.5
    for value, color in [*CLASS_COLORS.items(), (255, IGNORE_COLOR)]:
        where = (label == value) & off_border
        assert where.any() or value == 2
        assert (ref[where] == color).all(), value
    # the Q5 panel: its leaves in class colours, its mixed nodes white
    y, x = panel_origin(2, HEIGHT, WIDTH, scale)
    q5 = rgb[y:y + HEIGHT * scale, x:x + WIDTH * scale]
    s = 32 * scale
    for (r, c), v in zip(levels[0].yx, levels[0].value):
        centre = tuple(q5[r * s + s // 2, c * s + s // 2])
        assert centre == (MIXED_COLOR if v == 4 else CLASS_COLORS.get(int(v), IGNORE_COLOR))


def test_frame_by_index_and_bad_requests(shard, tmp_path):
    path, _ = shard
    assert _run(path, "--frame", "2", "--png", tmp_path / "a.png").exit_code == 0
    result = _run(path, "--frame", "nope", "--png", tmp_path / "b.png")
    assert result.exit_code != 0 and "no frame 'nope'" in result.output and "frame_0000" in result.output
    assert not (tmp_path / "b.png").exists()
    result = _run(path, "--png", tmp_path / "c.png")
    assert result.exit_code != 0 and "--png needs --frame" in result.output
    not_h5 = tmp_path / "x.h5"
    not_h5.write_text("text")
    result = _run(not_h5)
    assert result.exit_code != 0 and len(result.output.strip().splitlines()) == 1
    assert "x.h5" in result.output and "not a readable HDF5 file" in result.output
