"""The labelling run: determinism across workers and splits, resume, kill -9, failures, refusals."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from labels.config import LabelConfig
from pipeline.depth.backends import make_backend
from pipeline.labelling.run import LabellingError, LabelRunConfig, merge_index, run_labelling
from pipeline.shards.store import ShardReader, read_index
from tests._labels_helpers import FakeManifest

REPO = Path(__file__).resolve().parents[1]
CONFIG = LabelConfig(disparity_tolerance=0.1)


def run(out, manifest=None, **kwargs):
    kwargs.setdefault("frames_per_shard", 3)
    kwargs.setdefault("progress", False)
    return run_labelling(manifest or FakeManifest(8), out, make_backend("gt"), CONFIG, LabelRunConfig(**kwargs))


def digests(directory: Path) -> dict[str, dict[str, str]]:
    """sha256 of every dataset's bytes, per shard file."""
    found = {}
    for path in sorted(directory.glob("shard-*.h5")):
        with h5py.File(path, "r") as f:
            per = {}
            f.visititems(lambda name, obj: per.__setitem__(name, hashlib.sha256(obj[()].tobytes()).hexdigest())
                         if isinstance(obj, h5py.Dataset) else None)
        found[path.name] = per
    return found


def file_hashes(directory: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.glob("shard-*.h5"))}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference")
    run(out)
    return out


def test_reference_run_layout(reference):
    index = read_index(reference)
    assert [s["file"] for s in index["shards"]] == ["shard-00000.h5", "shard-00001.h5", "shard-00002.h5"]
    assert index["num_frames"] == 8 and index["image_width"] == 320 and index["image_height"] == 96
    reader = ShardReader(reference / "shard-00001.h5")
    assert reader.frame_ids == [f"stereo2015_training_{i:06d}" for i in (3, 4, 5)]
    assert reader.attrs["config_hash"] == index["config_hash"]
    assert not [p for p in reference.iterdir() if p.name.startswith(".")]


def test_two_workers_give_identical_files(reference, tmp_path):
    run(tmp_path, workers=2)
    assert digests(tmp_path) == digests(reference)
    assert file_hashes(tmp_path) == file_hashes(reference)


def test_two_way_split_gives_identical_files(reference, tmp_path):
    run(tmp_path, num_shards=2, shard_index=1)
    assert sorted(file_hashes(tmp_path)) == ["shard-00001.h5"]
    with pytest.raises(LabellingError, match="1 index part missing: index-0-of-2.json"):
        merge_index(tmp_path)
    run(tmp_path, num_shards=2, shard_index=0, workers=2)
    merge_index(tmp_path)
    assert file_hashes(tmp_path) == file_hashes(reference)
    merged, ref = read_index(tmp_path), read_index(reference)
    assert merged["shards"] == ref["shards"] and merged["config_hash"] == ref["config_hash"]


def test_verify_checks_a_split_runs_folder_before_the_merge(tmp_path):
    from pipeline.shard_tools.verify import verify_paths

    run(tmp_path, num_shards=2, shard_index=0)
    report = verify_paths([tmp_path])
    # the shards are intact; the part the merge would wait for is named (issue 31: verify said OK)
    assert report.shards == 2 and [p.message for p in report.problems] == [
        "index part missing: the task `labels ... --num-shards 2 --shard-index 1` has not finished (or not run)"]
    assert report.problems[0].shard == str(tmp_path / "index-1-of-2.json")
    assert "checked against the 1 part(s) of a split run" in report.notes[0]
    run(tmp_path, num_shards=2, shard_index=1)
    assert verify_paths([tmp_path]).problems == []


def test_resume_keeps_complete_shards_and_redoes_the_rest(reference, tmp_path):
    run(tmp_path)
    (tmp_path / "shard-00001.h5").unlink()
    (tmp_path / "shard-00002.h5").write_bytes(b"truncated")
    summary = run(tmp_path)
    assert summary.kept == [0] and summary.written == [1, 2]
    assert file_hashes(tmp_path) == file_hashes(reference)


KILL_SCRIPT = """
import sys
from labels.config import LabelConfig
from pipeline.depth.backends import make_backend
from pipeline.labelling.run import LabelRunConfig, run_labelling
from tests._labels_helpers import FakeManifest
run_labelling(FakeManifest(8, delay=0.25), sys.argv[1], make_backend("gt"), LabelConfig(disparity_tolerance=0.1),
              LabelRunConfig(frames_per_shard=3, progress=False))
"""


@pytest.mark.slow
def test_kill_9_then_rerun_equals_uninterrupted(reference, tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(tmp_path)], cwd=REPO)
    deadline = time.monotonic() + 60
    # Kill once the first shard is in place and the second is being written.
    while not (tmp_path / "shard-00000.h5").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(0.3)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    left = sorted(p.name for p in tmp_path.iterdir())
    assert "index.json" not in left and "shard-00002.h5" not in left, left
    assert any(name.endswith(".tmp") for name in left), left  # it really died mid-shard
    summary = run(tmp_path)
    assert 0 in summary.kept
    assert file_hashes(tmp_path) == file_hashes(reference)
    assert read_index(tmp_path)["shards"] == read_index(reference)["shards"]
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_failed_frame_is_recorded_and_the_rest_labelled(tmp_path):
    summary = run(tmp_path, manifest=FakeManifest(5, bad=(1,)))
    assert [f[0] for f in summary.failures] == ["stereo2015_training_000001"]
    assert "corrupt PNG" in (tmp_path / "failures.csv").read_text()
    assert read_index(tmp_path)["num_frames"] == 4
    assert ShardReader(tmp_path / "shard-00000.h5").frame_ids == ["stereo2015_training_000000",
                                                                  "stereo2015_training_000002"]
    # Resume keeps the shard, and the failure is still reported from it.
    again = run(tmp_path, manifest=FakeManifest(5, bad=(1,)))
    assert again.kept == [0, 1] and [f[0] for f in again.failures] == ["stereo2015_training_000001"]


def test_differing_config_is_refused_unless_overwrite(tmp_path):
    run(tmp_path)
    with pytest.raises(LabellingError, match="different config"):
        run(tmp_path, frames_per_shard=4)
    summary = run(tmp_path, frames_per_shard=4, overwrite=True)
    assert summary.written == [0, 1] and read_index(tmp_path)["frames_per_shard"] == 4


def test_unwritable_output_fails_before_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(LabellingError, match="not writable"):
        run(blocker / "out", manifest=FakeManifest(2, bad=(0, 1)))


def test_depth_in_the_main_process_gives_identical_files(reference, tmp_path):
    # The path a CUDA backend takes with --workers > 1: workers read and finish, the main process depths.
    run(tmp_path, workers=2, depth_in_main=True)
    assert file_hashes(tmp_path) == file_hashes(reference)
    bad = run(tmp_path / "bad", manifest=FakeManifest(5, bad=(1, 4)), workers=2, depth_in_main=True)
    assert [f[0][-1] for f in bad.failures] == ["1", "4"]


def test_store_depth_and_resize(tmp_path):
    manifest = FakeManifest(2, width=330, height=100)
    config = LabelConfig(disparity_tolerance=0.1, resize=(160, 64))
    run_labelling(manifest, tmp_path, make_backend("gt"), config,
                  LabelRunConfig(frames_per_shard=4, store_depth=True, progress=False))
    reader = ShardReader(tmp_path / "shard-00000.h5")
    assert reader.read_label(0).shape == (64, 160) and reader.read_image(1).shape == (64, 160, 3)
    meta = reader.read_meta(0)
    assert meta["crop"].tolist() == [0, 0, 330, 100] and meta["orig_size"].tolist() == [330, 100]
    depth, label = reader.read_depth(0), reader.read_label(0)
    # depth is stored where it is valid; ignore also covers valid pixels the road cannot decide (labels.segment)
    assert (label[depth == 0] == 255).all() and (depth[label != 255] > 0).all() and (depth > 0).mean() > 0.5
    assert reader.attrs["config"]["labels"]["resize"] == [160, 64]


def test_merge_refuses_parts_of_different_runs(tmp_path):
    run(tmp_path, num_shards=2, shard_index=0)
    other = tmp_path / "other"
    run(other, num_shards=2, shard_index=1, frames_per_shard=4)
    (other / "index-1-of-2.json").rename(tmp_path / "index-1-of-2.json")
    with pytest.raises(LabellingError, match="different config_hash"):
        merge_index(tmp_path)
    assert not (tmp_path / "index.json").exists()
