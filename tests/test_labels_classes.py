"""The class table pinned: every class's id, name and RGB colour (the paper's figs. 1-2), as the
label maps, the pictures and the shards' attributes see it.  A changed colour must be a decision,
made here too, not a side effect."""

from __future__ import annotations

import numpy as np
import pytest

from labels import quadtree
from pipeline.base import draw
from pipeline.shards.store import ShardReader

from _shards_helpers import write_shards

# (id, name, RGB): ground gray, close red, middle yellow, far green; the two non-classes after them.
CLASSES = [(0, "ground", (128, 128, 128)), (1, "close", (255, 0, 0)), (2, "middle", (255, 255, 0)),
           (3, "far", (0, 200, 0))]
NON_CLASSES = [(4, "mixed", (255, 255, 255)), (255, "ignore", (0, 0, 0))]


def test_the_table_has_exactly_these_classes():
    assert quadtree.NUM_CLASSES == len(CLASSES)
    assert list(quadtree.CLASS_NAMES) == [name for _, name, _ in CLASSES]
    assert (quadtree.MIXED, quadtree.IGNORE) == tuple(value for value, _, _ in NON_CLASSES)


@pytest.mark.parametrize("class_id, name, rgb", CLASSES, ids=[name for _, name, _ in CLASSES])
def test_class_id_name_and_colour(class_id, name, rgb):
    assert getattr(quadtree, name.upper()) == class_id
    assert quadtree.CLASS_NAMES[class_id] == name
    assert tuple(quadtree.CLASS_COLORS[class_id]) == rgb
    assert draw.CLASS_COLORS[class_id] == rgb


@pytest.mark.parametrize("value, name, rgb", CLASSES + NON_CLASSES, ids=[n for _, n, _ in CLASSES + NON_CLASSES])
def test_pictures_paint_each_value_in_its_colour(value, name, rgb):
    picture = draw.colourise(np.full((2, 3), value, np.uint8))
    assert picture.dtype == np.uint8 and (picture == np.array(rgb, np.uint8)).all(), name


def test_shards_record_the_same_table(tmp_path):
    write_shards(tmp_path, frames_per_shard=(1,))
    with ShardReader(tmp_path / "shard-00000.h5") as reader:
        attrs = reader.attrs
    assert list(attrs["class_names"]) == [name for _, name, _ in CLASSES]
    assert [tuple(rgb) for rgb in attrs["class_colors"]] == [rgb for _, _, rgb in CLASSES]
