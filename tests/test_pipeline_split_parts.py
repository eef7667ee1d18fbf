"""A labelling run split over machines (`labels --num-shards M --shard-index I`), seen from `verify`,
`index` and the shares themselves (issue 31): verify fails where index refuses and names the missing
parts; index waits only for the parts that can exist, and caps its list; a share with more tasks
than shard groups says so; a share points only to files it writes."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.synth import SynthConfig, write_synth

FRAMES = 8  # one frame per shard group: 8 groups


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("split") / "kitti"
    write_synth(root, SynthConfig(frames=FRAMES, layout="raw", width=320, height=96, seed=0), progress=False)
    return root


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _share(root, out, index, of, *extra):
    return _run("labels", root, "--out", out, "--depth", "gt", "--frames-per-shard", "1", "--num-levels", "4",
                "--no-progress", "--num-shards", of, "--shard-index", index, *extra)


def test_verify_fails_and_names_the_missing_parts_where_index_refuses(root, tmp_path):
    out = tmp_path / "s"
    assert _share(root, out, 0, 3).exit_code == 0
    merged = _run("index", out)
    assert merged.exit_code == 1  # index refuses ...
    result = _run("verify", out, "--no-progress")
    assert result.exit_code == 1, result.output  # ... and so does verify (it said OK)
    assert "OK" not in result.stdout
    lines = [line for line in result.stdout.splitlines() if "missing" in line]
    assert len(lines) == 2 and "index-1-of-3.json" in lines[0] and "index-2-of-3.json" in lines[1], result.stdout
    assert "--shard-index 1" in lines[0]  # which task to (re)run
    doc = json.loads(_run("verify", out, "--json").stdout)
    assert doc["ok"] is False and [Path(p["shard"]).name for p in doc["problems"]] == \
        ["index-1-of-3.json", "index-2-of-3.json"]
    for i in (1, 2):
        assert _share(root, out, i, 3).exit_code == 0
    done = _run("verify", out, "--no-progress")
    assert done.exit_code == 0 and "OK" in done.stdout, done.output  # every part there: intact, merge due
    assert _run("index", out).exit_code == 0 and _run("verify", out, "--no-progress").exit_code == 0


def test_verify_fails_on_parts_of_two_runs(root, tmp_path):
    out = tmp_path / "s"
    assert _share(root, out, 0, 2).exit_code == 0
    assert _share(root, out, 1, 2).exit_code == 0
    part = json.loads((out / "index-1-of-2.json").read_text())
    part["num_groups"] = 9
    (out / "index-1-of-2.json").write_text(json.dumps(part))
    assert _run("index", out).exit_code == 1
    result = _run("verify", out, "--no-progress")
    assert result.exit_code == 1 and "num_groups" in result.stdout and "index-1-of-2.json" in result.stdout


def test_more_tasks_than_groups_says_so_and_index_waits_only_for_parts_that_can_exist(root, tmp_path):
    out = tmp_path / "s"
    tasks = FRAMES + 4  # 12 tasks, 8 groups: tasks 8..11 label nothing
    first = _share(root, out, 0, tasks)
    assert first.exit_code == 0, first.output
    note = [line for line in first.stderr.splitlines() if "--num-shards 12" in line]
    assert len(note) == 1 and "8 shard groups" in note[0] and "8..11" in note[0], first.stderr
    idle = _share(root, out, 10, tasks)
    assert idle.exit_code == 0 and "nothing to label" in idle.stderr, idle.output
    for i in range(1, FRAMES):
        assert _share(root, out, i, tasks).exit_code == 0
    merged = _run("index", out)  # parts 8, 9 and 11 were never written: none can hold a group
    assert merged.exit_code == 0, merged.output
    assert f"{FRAMES} frames in {FRAMES} shards" in merged.stdout
    assert _run("verify", out, "--no-progress").exit_code == 0


def test_index_caps_the_list_of_missing_parts(root, tmp_path):
    out = tmp_path / "s"
    assert _share(root, out, 0, 200).exit_code == 0
    merged = _run("index", out)
    assert merged.exit_code == 1
    (line,) = merged.output.strip().splitlines()
    # 8 groups: only parts 1..7 can exist (not 199 names of parts that never will)
    assert "7 index parts missing, e.g. index-1-of-200.json, index-2-of-200.json, index-3-of-200.json" in line
    assert "index-8-of-200.json" not in line and len(line) < 400, line
    verify = _run("verify", out, "--no-progress")
    assert verify.exit_code == 1 and "7 index parts missing" in verify.stdout


def test_the_missing_parts_text():
    from pipeline.shards.parts import missing_parts, missing_text, needed_parts

    assert needed_parts(200, 172) == list(range(172)) and needed_parts(4, 172) == [0, 1, 2, 3]
    names = missing_parts({0}, 200, 200)
    assert len(names) == 199 and names[0] == "index-1-of-200.json"
    text = missing_text(names)
    assert text.startswith("199 index parts missing, e.g. index-1-of-200.json, index-2-of-200.json, "
                           "index-3-of-200.json, ...") and len(text) < 300
    assert missing_text(["index-1-of-2.json"]) == "1 index part missing: index-1-of-2.json"


def test_a_share_points_to_a_file_it_writes(root, tmp_path):
    broken = tmp_path / "kitti"
    shutil.copytree(root, broken)
    right = sorted(broken.rglob("image_03/data/*.png"))[0]
    right.unlink()  # that frame fails: no right image (the scan skips it)
    out = tmp_path / "s"
    share = _share(broken, out, 0, 2)
    assert share.exit_code == 1, share.output
    (line,) = [line for line in share.stderr.splitlines() if "failed" in line]
    pointed = re.search(r"\(listed in (\S+?)[,;)]", line)
    assert pointed and Path(pointed.group(1)).is_file(), line  # main: "see OUT/failures.csv", never written
    assert not (out / "failures.csv").exists()
    assert "qseg-pipeline index" in line
