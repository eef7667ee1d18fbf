"""pipeline.base.draw: class colours, cell borders, level panels, bar charts, PNG output."""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from pipeline.base import draw


def _lvl(level, yx, value):
    return SimpleNamespace(level=level, yx=np.array(yx, dtype=np.int32).reshape(-1, 2),
                           value=np.array(value, dtype=np.uint8))


# an 8x8 image, two levels: Q2 (4x4-pixel cells; the top-right one mixed) and Q1 below it
TREE = [
    _lvl(2, [[0, 0], [0, 1], [1, 0], [1, 1]], [0, 4, 1, 255]),
    _lvl(1, [[0, 2], [0, 3], [1, 2], [1, 3]], [2, 3, 3, 3]),
]


def test_colourise_uses_the_paper_colours():
    label = np.array([[0, 1, 2], [3, 4, 255]], dtype=np.uint8)
    rgb = draw.colourise(label)
    assert rgb.shape == (2, 3, 3) and rgb.dtype == np.uint8
    assert tuple(rgb[0, 0]) == draw.CLASS_COLORS[0] == (128, 128, 128)
    assert tuple(rgb[0, 1]) == (255, 0, 0)
    assert tuple(rgb[0, 2]) == (255, 255, 0)
    assert tuple(rgb[1, 1]) == (255, 255, 255) and tuple(rgb[1, 2]) == (0, 0, 0)
    assert tuple(draw.colourise(np.array([[7]], dtype=np.uint8))[0, 0]) == (255, 0, 255)


def test_leaf_ids_partition_and_borders():
    ids = draw.leaf_id_map(TREE, 8, 8)
    assert (ids >= 0).all()
    assert len(np.unique(ids)) == 3 + 4  # three Q2 leaves, four Q1 leaves
    mask = draw.border_mask(ids)
    # one pixel wide: the top row and left column of each cell, and the outer frame
    assert not mask[1:3, 1:3].any() and mask[4, 1] and mask[1, 4] and mask[0, 0] and mask[7, 7]
    assert not mask[5, 5]  # inside the bottom-right Q2 leaf
    assert mask[2, 6] and not mask[1, 5]  # between the Q1 cells of the top-right block
    # 2-px Q1 cells are below the default min_cell of 4 on screen: outlined as one region
    coarse_only = draw.quadtree_border_mask(TREE, 8, 8)
    assert not coarse_only[2, 6] and coarse_only[4, 6]
    # at scale 2 the Q1 cells are 4 px on screen and get their borders
    big = draw.quadtree_border_mask(TREE, 8, 8, scale=2)
    assert big.shape == (16, 16) and big[4, 12] and not big[2, 10]
    out = draw.draw_quadtree_borders(draw.colourise(np.zeros((8, 8), np.uint8)), TREE)
    assert tuple(out[4, 1]) == draw.BORDER_COLOR and tuple(out[1, 1]) == draw.CLASS_COLORS[0]


def test_level_panel_shows_what_the_level_decides():
    coarse = draw.level_panel(TREE, 0, 8, 8)
    assert tuple(coarse[1, 1]) == draw.CLASS_COLORS[0]
    assert tuple(coarse[1, 5]) == draw.MIXED_COLOR  # the mixed node, left to Q1
    assert tuple(coarse[5, 5]) == draw.IGNORE_COLOR  # the ignore leaf
    fine = draw.level_panel(TREE, 1, 8, 8, scale=2, dim=0.5)
    assert fine.shape == (16, 16, 3)
    assert tuple(fine[10, 2]) == tuple(int(c * 0.5) for c in draw.CLASS_COLORS[1])  # dimmed Q2 leaf
    assert tuple(fine[3, 11]) == draw.CLASS_COLORS[2]  # Q1 cell (0, 2), inside its 4x4 on screen
    assert tuple(fine[3, 14]) == draw.CLASS_COLORS[3]  # Q1 cell (0, 3)
    assert tuple(fine[4, 12]) == draw.BORDER_COLOR


def test_bar_chart_and_tile_sizes():
    img = draw.bar_chart(["a", "b", "c"], [0.5, 0.25, 0.0], title="t", size=(200, 300))
    assert img.shape == (200, 300, 3) and img.dtype == np.uint8
    assert (img != 255).any()
    grouped = draw.bar_chart(["a", "b"], [[1, 2], [3, 4]], series=["x", "y"], size=(150, 250))
    assert grouped.shape == (150, 250, 3)
    with pytest.raises(ValueError, match="categories"):
        draw.bar_chart(["a"], [1, 2])
    t = draw.tile([np.zeros((10, 20, 3), np.uint8)] * 3, cols=2, pad=4)
    assert t.shape == (2 * 10 + 3 * 4, 2 * 20 + 3 * 4, 3)
    assert draw.titled(np.zeros((10, 20, 3), np.uint8), "x").shape == (10 + draw.TITLE_HEIGHT, 20, 3)


def test_save_png_round_trips_rgb(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    path = tmp_path / "x.png"
    draw.save_png(path, rgb)
    back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    assert np.array_equal(back, rgb)
    assert list(tmp_path.iterdir()) == [path]
