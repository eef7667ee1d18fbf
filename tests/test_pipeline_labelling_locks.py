"""Issue 31 defect 5: a whole labelling run and any share of a split run of the same --out exclude
each other (the share's --overwrite deleted the running run's temp shard); shares run side by side.
Real processes, the real `labels` command."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.base.run_lock import RunLocked, hold_run_lock, hold_share_locks
from pipeline.shards.store import read_index
from tests.test_pipeline_labelling import REPO
from tests.test_pipeline_labelling_faults import leftovers, wait_for

# `labels` over FakeManifest scenes (320x96); while the file GATE exists, each frame waits for it to
# go (so a run stays in the middle of its work until the test lets it finish).  --out, GATE and the
# extra flags (JSON) come from argv.
CLI_SCRIPT = """
import json, os, sys, time
import pipeline.inputs.manifest
from tests._labels_helpers import FakeManifest

class Gated(FakeManifest):
    def load_frame(self, i):
        deadline = time.monotonic() + 120
        while os.path.exists(sys.argv[3]) and time.monotonic() < deadline:
            time.sleep(0.05)
        return super().load_frame(i)

pipeline.inputs.manifest.manifest_or_root = lambda source, **kwargs: Gated(8)
from pipeline.cli import main
main(["labels", sys.argv[1], "--out", sys.argv[2], "--depth", "gt", "--workers", "1", "--no-progress",
      "--frames-per-shard", "2", *json.loads(sys.argv[4])])
"""
FRAMES = 8


def start(tmp_path: Path, out: Path, gate: Path | None, *flags: str) -> subprocess.Popen:
    """`labels` into `out`, held in its first frame while `gate` exists."""
    return subprocess.Popen([sys.executable, "-c", CLI_SCRIPT, str(tmp_path), str(out), str(gate or tmp_path / "none"),
                             json.dumps(flags)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})


def gate(tmp_path: Path) -> Path:
    path = tmp_path / "gate"
    path.touch()
    return path


def ended(proc: subprocess.Popen) -> tuple[int, str]:
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


def share(i: int, *more: str) -> tuple[str, ...]:
    return ("--num-shards", "2", "--shard-index", str(i), *more)


def refused(proc: subprocess.Popen, *fragments: str) -> str:
    code, err = ended(proc)
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and lines[0].startswith("Error: "), err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


@pytest.mark.slow
def test_a_share_with_overwrite_is_refused_while_a_whole_run_writes(tmp_path):
    # Main: the share started, deleted the whole run's .shard-00000.h5.*.tmp, and the whole run died.
    out = tmp_path / "out"
    held = gate(tmp_path)
    whole = start(tmp_path, out, held)
    try:
        wait_for(lambda: any(out.glob(".shard-*.tmp")), whole)
        line = refused(start(tmp_path, out, None, *share(0, "--overwrite")),
                       str(out), "another labelling run is writing here", f"pid {whole.pid} on ")
        assert "share" not in line.split("(")[1].split(")")[0]  # the holder is the whole run
        held.unlink()
        code, err = ended(whole)
    finally:
        whole.kill()
    assert code == 0, err
    assert read_index(out)["num_frames"] == FRAMES and leftovers(out) == []


@pytest.mark.slow
def test_a_whole_run_is_refused_while_a_share_writes_and_shares_run_side_by_side(tmp_path):
    out = tmp_path / "out"
    held = gate(tmp_path)
    first = start(tmp_path, out, held, *share(0))
    try:
        wait_for(lambda: any(out.glob(".shard-*.tmp")), first)
        refused(start(tmp_path, out, None), str(out), "a split labelling run is writing here",
                f"share 0 of 2: pid {first.pid} on ")
        refused(start(tmp_path, out, None, *share(1, "--overwrite")), "share 0 of 2: pid", "--overwrite")
        refused(start(tmp_path, out, None, *share(0)), "another labelling run is writing here",
                f"share 0 of 2: pid {first.pid}")  # the same share twice: as before
        second = start(tmp_path, out, None, *share(1))  # the other share: side by side
        assert ended(second) == (0, "")
        held.unlink()
        code, err = ended(first)
    finally:
        first.kill()
    assert code == 0, err
    assert sorted(p.name for p in out.glob("index-*.json")) == ["index-0-of-2.json", "index-1-of-2.json"]
    assert leftovers(out) == []  # the last share out removed the shared .lock


def test_the_folder_lock_in_process(tmp_path):
    with hold_share_locks(tmp_path, 0, 2, exclusive=False):
        with hold_share_locks(tmp_path, 1, 2, exclusive=False):  # shares together
            with pytest.raises(RunLocked, match="a split labelling run is writing here"):
                with hold_run_lock(tmp_path):
                    pass
        assert (tmp_path / ".lock").exists()  # share 0 still holds it
    assert leftovers(tmp_path) == []
    with hold_run_lock(tmp_path, what="stereonet training run"):  # the holder's own kind is named
        with pytest.raises(RunLocked, match="another stereonet training run is writing here"):
            with hold_share_locks(tmp_path, 0, 2, exclusive=False):
                pass
