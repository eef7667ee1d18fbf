"""`qseg-pipeline verify`: passes on good shards, names each kind of damage with shard, frame, dataset."""

import json
import shutil

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from _shards_helpers import write_shards
from tests._faults_helpers import flip_chunk_byte
from labels.quadtree import MIXED
from pipeline.cli import main
from pipeline.shard_tools.verify import verify_paths


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    out = tmp_path_factory.mktemp("good")
    write_shards(out, frames_per_shard=(3, 2))
    return out


@pytest.fixture
def shards(pristine, tmp_path):
    """A fresh copy of good shards that a test may damage."""
    return shutil.copytree(pristine, tmp_path / "shards")


def _verify(*paths):
    return CliRunner().invoke(main, ["verify", *map(str, paths)])


def _problems(*paths):
    return verify_paths(paths).problems


def test_good_shards_pass(shards):
    result = _verify(shards)
    assert result.exit_code == 0, result.output
    assert "2 shard(s), 5 frame(s): OK" in result.stdout
    doc = json.loads(_verify(shards, "--json").stdout)
    assert doc == {"ok": True, "shards": 2, "frames": 5, "problems": [], "notes": []}


def test_no_progress_silences_the_bar_as_labels_does(shards):
    """A script passing --no-progress to labels and verify alike gets no bar (and no usage error)."""
    shown, quiet = _verify(shards), _verify(shards, "--no-progress")
    assert shown.exit_code == quiet.exit_code == 0, quiet.output
    assert "verify:" in shown.stderr and "shard" in shown.stderr  # tqdm's bar, on stderr
    assert quiet.stderr == "" and quiet.stdout == shown.stdout


def _split_index(shards):
    """Turn the folder into a split run's before `qseg-pipeline index`: one index part per shard."""
    index = json.loads((shards / "index.json").read_text())
    for i, entry in enumerate(index["shards"]):
        part = {**index, "shards": [entry], "num_frames": entry["frames"]}
        (shards / f"index-{i}-of-2.json").write_text(json.dumps(part))
    (shards / "index.json").unlink()


def test_a_split_run_is_checked_against_its_index_parts(shards):
    _split_index(shards)
    result = _verify(shards)
    assert result.exit_code == 0, result.output
    assert "no index.json yet; checked against the 2 part(s) of a split run" in result.stdout
    assert json.loads(_verify(shards, "--json").stdout)["notes"][0].startswith(f"{shards}: no index.json yet")
    part = json.loads((shards / "index-1-of-2.json").read_text())
    part["shards"][0]["sha256"] = "0" * 64
    (shards / "index-1-of-2.json").write_text(json.dumps(part))
    assert [(p.shard.rsplit("/", 1)[-1], p.dataset) for p in _problems(shards)] == [("index-1-of-2.json", "shard-00001.h5")]
    (shards / "index-1-of-2.json").unlink()
    assert [p.message for p in _problems(shards)] == ["shard file not listed in the index"]


def test_a_part_from_before_num_frames_says_so(shards):
    """Parts written before the writer recorded num_frames: the problem says what happened and what to do."""
    _split_index(shards)
    part = json.loads((shards / "index-0-of-2.json").read_text())
    del part["num_frames"]
    (shards / "index-0-of-2.json").write_text(json.dumps(part))
    (problem,) = _problems(shards)
    assert problem.dataset == "num_frames" and problem.shard.endswith("index-0-of-2.json")
    assert problem.message.startswith(f"missing, the shards listed hold {part['shards'][0]['frames']}: a part written before")
    assert "rerunning the task" in problem.message


def test_flipped_byte_inside_a_dataset(shards):
    path = shards / "shard-00000.h5"
    flip_chunk_byte(path, "label", 1)  # frame 1's chunk of the dense maps
    result = _verify(shards)
    assert result.exit_code == 1
    hits = [p for p in _problems(path) if p.dataset == "label"]
    assert len(hits) == 1 and hits[0].frame == "frame_0001" and "unreadable" in hits[0].message
    assert "shard-00000.h5 frame frame_0001 [label]" in result.stdout


def test_truncated_file(shards):
    path = shards / "shard-00001.h5"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 100])
    result = _verify(shards)
    assert result.exit_code == 1
    [problem] = _problems(path)
    assert "truncated file" in problem.message and problem.shard == str(path)


def test_missing_completion_flag(shards):
    path = shards / "shard-00000.h5"
    with h5py.File(path, "r+") as f:
        del f.attrs["complete"]
    assert _verify(shards).exit_code == 1
    assert any(p.dataset == "complete" and "completion flag" in p.message for p in _problems(path))


def test_overlapping_node(shards):
    path = shards / "shard-00000.h5"
    with h5py.File(path, "r+") as f:
        off = f["quadtree/q2/offsets"][:]
        value = f["quadtree/q2/value"][off[2]:off[3]]
        yx = f["quadtree/q2/yx"][:]
        leaves = np.flatnonzero(value != MIXED) + off[2]
        yx[leaves[1]] = yx[leaves[0]]  # frame 2: a Q2 leaf moved onto another one
        f["quadtree/q2/yx"][:] = yx
    problems = [p for p in _problems(path) if p.frame == "frame_0002"]
    # a 4x4 leaf on top of another: 16 pixels twice, the 16 it left uncovered
    assert any(p.dataset == "quadtree" and "16 pixel(s) covered more than once (overlap), 16 not covered (gap)"
               in p.message for p in problems), problems
    assert all(p.frame == "frame_0002" for p in _problems(path))
    assert _verify(path).exit_code == 1


def test_wrong_sha256_in_the_index(shards):
    index = json.loads((shards / "index.json").read_text())
    index["shards"][1]["sha256"] = "0" * 64
    (shards / "index.json").write_text(json.dumps(index))
    result = _verify(shards)
    assert result.exit_code == 1
    [problem] = _problems(shards)
    assert problem.shard.endswith("index.json") and problem.dataset == "shard-00001.h5"
    assert "sha256" in problem.message


def test_index_lists_every_file_and_counts(shards):
    shutil.copy(shards / "shard-00000.h5", shards / "shard-00009.h5")
    index = json.loads((shards / "index.json").read_text())
    index["shards"][0]["frames"] = 4
    (shards / "index.json").write_text(json.dumps(index))
    messages = [str(p) for p in _problems(shards)]
    assert any("shard-00009.h5" in m and "not listed" in m for m in messages)
    assert any("index says 4 frames, the file has 3" in m for m in messages)


def test_wrong_counts_and_values(shards):
    path = shards / "shard-00001.h5"
    with h5py.File(path, "r+") as f:
        f["class_count"][0, 0] += 1
        value = f["quadtree/q0/value"][:]
        value[0] = 7
        f["quadtree/q0/value"][:] = value
    problems = _problems(path)
    assert any(p.dataset == "class_count" and p.frame == "frame_0003" for p in problems)
    assert any(p.dataset == "quadtree/q0/value" and "value 7" in p.message for p in problems)


def test_bad_inputs_one_line_each(shards, tmp_path):
    not_h5 = tmp_path / "x.h5"
    not_h5.write_bytes(b"not hdf5 at all" * 100)
    (tmp_path / "empty").mkdir()
    future = tmp_path / "future.h5"
    shutil.copy(shards / "shard-00000.h5", future)
    with h5py.File(future, "r+") as f:
        f.attrs["schema_version"] = 7
    result = _verify(not_h5, tmp_path / "empty", future)
    assert result.exit_code == 1
    lines = result.stdout.strip().splitlines()
    assert lines[0] == f"{not_h5}: not an HDF5 file (no HDF5 signature)"
    assert lines[1] == f"{tmp_path / 'empty'}: directory holds no shard files (*.h5)"
    assert lines[2].startswith(f"{future} [schema_version]: unknown schema_version 7")
    assert len(lines) == 4  # and the summary line
