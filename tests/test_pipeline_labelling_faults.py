"""Issue 11 section 1: `labels` under faults (dead worker, Ctrl-C, two runs, overwrite, corrupt
resume, disk full, runs that label nothing).  Each test failed on main before the fix."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.labelling.run import LabellingError
from pipeline.labelling.output import user_path, write_cause
from pipeline.shards.store import ShardReader, ShardWriter, read_index
from pipeline.synth import SynthConfig, write_synth
from tests._faults_helpers import flip_chunk_byte
from tests._labels_helpers import FakeManifest

from tests.test_pipeline_labelling import REPO, file_hashes, run  # run: FakeManifest(8), 3 frames per shard, gt


def leftovers(directory: Path) -> list[str]:
    """Hidden files (temporaries, the run lock) a finished or failed run must not leave."""
    if not directory.exists():
        return []
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("."))


def children(pid: int) -> list[int]:
    """Child process ids of `pid`, from /proc (field 4 of /proc/N/stat is the parent id)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rpartition(")")[2].split()[1]) == pid:
                found.append(int(entry))
    return found


def wait_for(condition, proc: subprocess.Popen, seconds: float = 60) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "timed out waiting"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "kitti"
    write_synth(root, SynthConfig(frames=4, layout="stereo2015", width=320, height=96, seed=2), progress=False)
    return root


def labels_cli(root: Path, out: Path, *extra: str):
    return CliRunner().invoke(main, ["labels", str(root), "--out", str(out), "--depth", "gt", "--frames-per-shard", "2",
                                     "--no-progress", *extra])


# --- a worker killed with kill -9; Ctrl-C ---------------------------------------------------------

RUN_SCRIPT = """
import sys
from labels.config import LabelConfig
from pipeline.depth.backends import make_backend
from pipeline.labelling.run import LabellingError, LabelRunConfig, run_labelling
from tests._labels_helpers import FakeManifest
try:
    run_labelling(FakeManifest(int(sys.argv[2]), delay=float(sys.argv[3])), sys.argv[1], make_backend("gt"),
                  LabelConfig(disparity_tolerance=0.1),
                  LabelRunConfig(frames_per_shard=3, workers=int(sys.argv[4]), progress=False))
except LabellingError as err:
    sys.exit(f"error: {err}")
"""


def start_run(out: Path, frames: int, delay: float, workers: int, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", RUN_SCRIPT, str(out), str(frames), str(delay), str(workers)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"}, **popen)


@pytest.mark.slow
def test_killed_worker_fails_fast_names_frames_and_resumes(tmp_path):
    out = tmp_path / "out"
    proc = start_run(out, 12, 0.4, 2)
    try:
        wait_for(lambda: (out / "shard-00000.h5").exists(), proc)
        workers = children(proc.pid)
        assert len(workers) == 2, workers
        os.kill(workers[0], signal.SIGKILL)  # what the OOM killer does
        _, err = proc.communicate(timeout=30)  # main: waits forever
    finally:
        proc.kill()
    assert proc.returncode == 1, err
    assert "a worker process died" in err and "stereo2015_training_0000" in err and "Traceback" not in err, err
    assert leftovers(out) == [] and not (out / "index.json").exists()
    for path in out.glob("shard-*.h5"):
        assert len(ShardReader(path)) == 3  # only complete shards stay
    summary = run(out, FakeManifest(12))
    assert 0 in summary.kept and read_index(out)["num_frames"] == 12
    reference = tmp_path / "reference"
    run(reference, FakeManifest(12))
    assert file_hashes(out) == file_hashes(reference)


CLI_SCRIPT = """
import sys
import pipeline.inputs.manifest
from tests._labels_helpers import FakeManifest
pipeline.inputs.manifest.manifest_or_root = lambda source, progress=False: FakeManifest(40, delay=0.2)
from pipeline.cli import main
main(["labels", sys.argv[1], "--out", sys.argv[2], "--depth", "gt", "--workers", "2", "--no-progress",
      "--frames-per-shard", "3"])
"""


@pytest.mark.slow
def test_sigint_during_pool_start_never_exits_0(tmp_path):
    # A job started with `&` from a script inherits SIGINT ignored; `kill -INT` must still stop it.
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", CLI_SCRIPT, str(tmp_path), str(out)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        wait_for(lambda: len(children(proc.pid)) == 2, proc)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, err  # main: 0, the run went on to the end
    assert "interrupted" in err and "Traceback" not in err, err
    assert not (out / "index.json").exists() and leftovers(out) == []


# --- two runs into one --out; --overwrite ---------------------------------------------------------

@pytest.mark.slow
def test_second_run_into_the_same_out_is_refused_naming_the_holder(tmp_path):
    out = tmp_path / "out"
    first = start_run(out, 9, 0.3, 1)
    try:
        wait_for(lambda: any(out.glob(".shard-*.tmp")), first)
        with pytest.raises(LabellingError, match=f"another labelling run is writing here \\(pid {first.pid} on "):
            run(out, FakeManifest(9))
        _, err = first.communicate(timeout=60)
    finally:
        first.kill()
    assert first.returncode == 0, err  # main: the second run deleted its temp file
    assert read_index(out)["num_frames"] == 9 and leftovers(out) == []


def test_lock_refusal_through_the_cli_is_one_line(tmp_path, synth_root):
    from pipeline.base.run_lock import hold_run_lock
    out = tmp_path / "out"
    out.mkdir()
    with hold_run_lock(out):
        result = labels_cli(synth_root, out)
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit)
    assert f"pid {os.getpid()} on " in result.output and len(result.output.strip().splitlines()) == 1


@pytest.mark.parametrize("first, second", [
    (dict(frames_per_shard=3), dict(frames_per_shard=4)),                       # 3 old shards, 2 new
    (dict(manifest=FakeManifest(12)), dict(manifest=FakeManifest(4))),          # another manifest
])
def test_overwrite_replaces_the_whole_output(tmp_path, first, second):
    run(tmp_path, **first)
    summary = run(tmp_path, overwrite=True, **second)
    names = sorted(p.name for p in tmp_path.iterdir())
    index = read_index(tmp_path)
    assert names == sorted([s["file"] for s in index["shards"]] + ["failures.csv", "index-0-of-1.json", "index.json"]), names
    total = sum(len(ShardReader(p)) for p in tmp_path.glob("shard-*.h5"))
    assert total == index["num_frames"] == summary.frames  # main: the old run's shards were counted too


def test_overwrite_of_a_split_share_drops_old_shards_beyond_the_new_run(tmp_path):
    run(tmp_path, frames_per_shard=2)  # 4 shards of the old config
    run(tmp_path, frames_per_shard=4, num_shards=2, shard_index=0, overwrite=True)
    assert sorted(p.name for p in tmp_path.glob("shard-*.h5")) == ["shard-00000.h5"]


# --- resume checks kept shards against the index --------------------------------------------------

def test_resume_relabels_a_shard_whose_bytes_differ_from_the_index(tmp_path, synth_root):
    out = tmp_path / "out"
    assert labels_cli(synth_root, out).exit_code == 0
    good = file_hashes(out)
    path = out / "shard-00001.h5"
    flip_chunk_byte(path, "label", 0)
    result = labels_cli(synth_root, out)
    assert result.exit_code == 0, result.output
    assert "shard-00001.h5: bytes differ from the index" in result.output and "relabelling" in result.output
    assert "1 new shards (1 kept)" in result.output  # main: both kept, the corrupt one re-hashed
    assert file_hashes(out) == good
    assert {s["file"]: s["sha256"] for s in read_index(out)["shards"]} == good


def test_resume_without_an_index_reads_a_kept_shard_back_before_trusting_it(tmp_path, synth_root):
    # Issue 21 item 3: with index.json and its part deleted there is no sha256 to compare with.
    out = tmp_path / "out"
    assert labels_cli(synth_root, out).exit_code == 0
    good = file_hashes(out)
    (out / "index.json").unlink()
    (out / "index-0-of-1.json").unlink()
    path = out / "shard-00001.h5"
    flip_chunk_byte(path, "image", 0)
    result = labels_cli(synth_root, out)
    assert result.exit_code == 0, result.output
    assert "shard-00001.h5: not listed in an index and fails verify" in result.output, result.output
    assert "1 new shards (1 kept)" in result.output  # main: "2 kept", the corrupt sha256 indexed as good
    assert file_hashes(out) == good
    assert CliRunner().invoke(main, ["verify", str(out)]).exit_code == 0


# --- disk full ------------------------------------------------------------------------------------

def test_disk_full_is_one_line_naming_the_shard_and_rerun_resumes(tmp_path, synth_root, monkeypatch):
    out = tmp_path / "out"
    add = ShardWriter.add

    def full_on_second_shard(self, frame):
        if self.path.name == "shard-00001.h5":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        add(self, frame)

    monkeypatch.setattr(ShardWriter, "add", full_on_second_shard)
    result = labels_cli(synth_root, out)
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), result.exception
    assert result.output.strip() == (f"Error: {out / 'shard-00001.h5'}: cannot write (No space left on device); "
                                     "complete shards are kept, rerun to resume")
    assert sorted(p.name for p in out.iterdir()) == ["shard-00000.h5"]
    monkeypatch.setattr(ShardWriter, "add", add)
    again = labels_cli(synth_root, out)
    assert again.exit_code == 0 and "1 new shards (1 kept)" in again.output
    assert read_index(out)["num_frames"] == 4


def test_write_errors_name_the_users_file_and_the_cause():
    h5py_style = OSError("Can't write data (file write failed: time = x, filename = '/o/.shard-00000.h5.ab12.tmp', "
                         "file descriptor = 5, errno = 28, error message = 'No space left on device', buf = 0x1)")
    assert write_cause(h5py_style) == "No space left on device"
    assert user_path("/o/.index.json.k2j4l5.tmp", Path("x")) == Path("/o/index.json")
    assert user_path(None, Path("/o/a.h5")) == Path("/o/a.h5")


# --- runs that cannot label anything leave nothing (or only failures.csv) -------------------------

def test_empty_root_leaves_no_output_directory(tmp_path):
    empty = tmp_path / "kitti"
    (empty / "training" / "image_2").mkdir(parents=True)
    (empty / "training" / "image_3").mkdir()
    out = tmp_path / "new" / "out"
    result = CliRunner().invoke(main, ["labels", str(empty), "--out", str(out), "--depth", "gt"])
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), result.output
    assert not (tmp_path / "new").exists()  # main: an empty --out stayed


def test_run_with_no_usable_frame_writes_no_empty_shard(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(LabellingError, match=r"no frame could be labelled \(4 failed; first: stereo2015_training_000000"):
        run(out, FakeManifest(4, bad=(0, 1, 2, 3)))
    assert sorted(p.name for p in out.iterdir()) == ["failures.csv"]  # main: 0-frame shards and an index
    assert (out / "failures.csv").read_text().count("corrupt PNG") == 4


# --- issue 21 item 10: the checkpoint's content, not its path's spelling, is in the config hash ----

@pytest.mark.slow
def test_the_same_checkpoint_by_another_path_resumes_and_another_file_does_not(tmp_path, monkeypatch):
    import shutil

    import torch

    from pipeline.depth.checkpoint import save_checkpoint
    from stereonet.model import build_model
    from tests._stereonet_helpers import small_config

    root = tmp_path / "k"
    write_synth(root, SynthConfig(frames=2, layout="stereo2015", width=128, height=64, seed=3), progress=False)
    torch.manual_seed(0)
    (tmp_path / "sn").mkdir()
    save_checkpoint(tmp_path / "sn" / "stereonet.pt", build_model(small_config()), step=0)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"

    def labels(checkpoint, *extra):
        return CliRunner().invoke(main, ["labels", str(root), "--out", str(out), "--depth", "stereonet",
                                         "--checkpoint", str(checkpoint), "--frames-per-shard", "1",
                                         "--num-levels", "4", "--no-progress", "--score-frames", "0", *extra])

    first = labels("sn/stereonet.pt")
    assert first.exit_code == 0, first.output
    again = labels(tmp_path / "sn" / "stereonet.pt")  # main: "written with a different config"
    assert again.exit_code == 0 and "0 new shards (2 kept)" in again.output, again.output
    shutil.copy(tmp_path / "sn" / "stereonet.pt", tmp_path / "copy.pt")
    assert labels("copy.pt").exit_code == 0  # the same bytes elsewhere: the same config
    torch.manual_seed(1)
    save_checkpoint(tmp_path / "sn" / "stereonet.pt", build_model(small_config()), step=0)
    other = labels("sn/stereonet.pt")  # another network at the same path: not the same config
    assert other.exit_code == 1 and "written with a different config" in other.output, other.output
