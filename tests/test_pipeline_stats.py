"""The pure stats aggregation (frame table in, numbers out) on hand-made frame tables."""

import numpy as np
import pandas as pd
import pytest

from _shards_helpers import frame_table
from pipeline.shard_tools.stats import StatsError, format_summary, level_names, summarize, summary_to_json


def _table():
    # two frames of 4x8 = 32 pixels, three levels (Q2, Q1, Q0)
    class_count = np.array([[10, 6, 0, 0, 16], [0, 8, 8, 8, 8]])
    nodes = np.array([[2, 4, 0], [2, 8, 16]])
    leaves = np.array([[1, 4, 0], [0, 4, 16]])
    area = np.array([[16, 16, 0], [0, 16, 16]])
    return frame_table(class_count, nodes, leaves, area, split=["train", "val"], drive=["a", "a"],
                        shard=["s0.h5", "s1.h5"], frame_id=["f0", "f1"])


def test_level_names_coarse_to_fine():
    assert level_names(6) == ["Q5", "Q4", "Q3", "Q2", "Q1", "Q0"]


def test_overall_numbers_by_hand():
    s = summarize(_table()).iloc[0]
    assert s["frames"] == 2
    # valid pixels: 16 + 24 = 40
    assert s["ground"] == pytest.approx(10 / 40)
    assert s["close"] == pytest.approx(14 / 40)
    assert s["middle"] == pytest.approx(8 / 40)
    assert s["far"] == pytest.approx(8 / 40)
    assert s["ignore"] == pytest.approx(24 / 64)
    assert [s["area_Q2"], s["area_Q1"], s["area_Q0"]] == pytest.approx([16 / 64, 32 / 64, 16 / 64])
    assert [s["nodes_Q2"], s["nodes_Q1"], s["nodes_Q0"]] == pytest.approx([2, 6, 8])
    assert [s["leaves_Q2"], s["leaves_Q1"], s["leaves_Q0"]] == pytest.approx([0.5, 4, 8])
    assert s["pixels_per_leaf"] == pytest.approx(64 / 25)


def test_by_split_groups_and_nan_for_no_valid_pixel():
    t = _table()
    t.loc[1, ["count_close", "count_middle", "count_far"]] = 0
    t.loc[1, "count_ignore"] = 32
    g = summarize(t, by="split")
    assert list(g.index) == ["train", "val"]
    assert g.loc["train", "ground"] == pytest.approx(10 / 16)
    assert np.isnan(g.loc["val", "ground"])
    assert g.loc["val", "ignore"] == 1.0


def test_group_by_unknown_column_is_refused():
    with pytest.raises(StatsError, match="colour"):
        summarize(_table(), by="colour")


def test_missing_columns_are_named():
    with pytest.raises(StatsError, match="leaves_q1"):
        summarize(_table().drop(columns=["leaves_q1"]))
    with pytest.raises(StatsError, match="leaf_area"):
        summarize(pd.DataFrame({"count_ground": [1]}))


def test_json_keys_and_table_text():
    t = _table()
    doc = summary_to_json(summarize(t), summarize(t, by="drive"))
    assert set(doc) >= {"frames", "class_fraction", "ignore_fraction", "level_area_fraction",
                        "level_nodes", "level_leaves", "pixels_per_leaf"}
    assert doc["by"] == "drive" and set(doc["groups"]) == {"a"}
    assert sum(doc["level_area_fraction"].values()) == pytest.approx(1.0)
    text = format_summary(summarize(t), summarize(t, by="split"))
    assert "Q2 area %" in text and "train" in text and "ground %" in text
