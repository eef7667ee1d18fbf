"""Issue 31 defects 6, 7 and smaller items for `stereonet train`: a proxy-cache file error is the same
one line with data workers as without (main printed `Error: )`), a killed data worker and SIGTERM end
in one line with the lock removed, a refused start leaves no empty --out, and another program's
--out is named as such.  Real processes for the kills; a real full disk and read-only folder."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.depth.proxy_cache import ProxyCache
from pipeline.depth.training import LAST
from pipeline.inputs.manifest import manifest_or_root
from stereonet.sgbm import SgbmConfig
from tests._disk_helpers import full_disk, read_only
from tests.test_pipeline_labelling import REPO
from tests.test_pipeline_labelling_faults import children, leftovers
from tests.test_pipeline_labelling_kills import alive
from tests.test_pipeline_stereo_streaming import TINY_MODEL_TOML


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("tiny")
    root = tmp / "synth"
    res = CliRunner().invoke(main, ["synth", str(root), "--frames", "3", "--size", "160x64", "--seed", "0"])
    assert res.exit_code == 0, res.output
    toml = tmp / "tiny.toml"
    toml.write_text(TINY_MODEL_TOML)
    return root, toml


def _args(tiny, out: Path, *extra: str) -> list[str]:
    root, toml = tiny
    return ["stereonet", "train", str(root), "--out", str(out), "--split", "all", "--crop", "64x32", "--batch-size",
            "1", "--config", str(toml), "--threads", "1", "--no-progress", *extra]


def _entries(tiny, cache: Path) -> list[Path]:
    """The cache entry of each of the root's frames."""
    manifest = manifest_or_root(tiny[0])
    proxies = ProxyCache(cache, SgbmConfig())
    frames = [manifest.load_frame(i) for i in range(len(manifest.rows))]
    return [proxies.path(proxies.key(f.left, f.right)) for f in frames]


def _cache_error(tiny, tmp_path: Path, cache: Path, workers: int) -> str:
    out = tmp_path / f"run{workers}"
    result = CliRunner().invoke(main, _args(tiny, out, "--steps", "2", "--supervision", "sgbm", "--proxy-cache",
                                            str(cache), "--workers", str(workers)))
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1, result.output
    assert not out.exists() or not (out / ".lock").exists()
    return errors[0]


def _dangling(tiny, cache: Path) -> str:
    cache.symlink_to(cache.parent / "gone")
    return f"{cache}: cannot write the SGBM proxy cache (a symbolic link to {cache.parent / 'gone'}, which does not exist)"


def _entry_folders(tiny, cache: Path) -> str:
    for entry in _entries(tiny, cache):
        entry.mkdir(parents=True)  # each frame's entry is a folder: found only when a batch is drawn
    return "cannot write the SGBM proxy cache (Is a directory)"


def _dangling_subfolders(tiny, cache: Path) -> str:
    cache.mkdir()
    for entry in _entries(tiny, cache):
        if not entry.parent.is_symlink():
            entry.parent.symlink_to(cache / "gone")
    return "which does not exist); free space or fix the folder, or pass another --proxy-cache"


@pytest.mark.parametrize("damage", [_dangling, _entry_folders, pytest.param(_dangling_subfolders, marks=pytest.mark.slow)])
def test_a_cache_file_error_is_the_same_line_with_data_workers(tiny, tmp_path, damage):
    # Main, --workers 2: `Error: )` (torch's re-raised text run through one_line).
    cache = tmp_path / "cache"
    expected = damage(tiny, cache)
    lines = {w: _cache_error(tiny, tmp_path, cache, w) for w in (0, 2)}
    assert lines[0] == lines[2], lines
    assert str(cache) in lines[2] and expected in lines[2], lines[2]
    assert "pipeline." not in lines[2] and "Error" not in lines[2][len("Error:"):]  # no class path


@pytest.mark.slow
def test_a_read_only_cache_is_one_line_naming_it(tiny, tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    with read_only(cache):
        lines = {w: _cache_error(tiny, tmp_path, cache, w) for w in (0, 2)}
    assert lines[0] == lines[2], lines
    assert lines[2].startswith(f"Error: {cache}: cannot write the SGBM proxy cache ("), lines[2]


def test_a_full_disk_under_the_cache_names_the_cache_not_the_out(tiny, tmp_path):
    # Main, --workers 0: "Error: RUN: cannot write (No space left on device)", naming --out.
    with full_disk(tmp_path / "disk") as disk:
        cache = disk / "cache"
        lines = {w: _cache_error(tiny, tmp_path, cache, w) for w in (0, 2)}
    assert lines[0] == lines[2], lines
    assert lines[2].startswith(f"Error: {cache}: cannot write the SGBM proxy cache (No space left on device)"), lines[2]
    assert str(tmp_path / "run0") not in lines[0]


def _train_process(tiny, out: Path) -> subprocess.Popen:
    args = _args(tiny, out, "--steps", "100000", "--workers", "1", "--set", "train.checkpoint_every=2")
    return subprocess.Popen([sys.executable, "-m", "pipeline.cli", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})


def _started(proc: subprocess.Popen, out: Path) -> list[int]:
    """Wait for the first checkpoint; the data worker's pid."""
    deadline = time.monotonic() + 120
    while not (out / LAST).exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint in 120 s"
        time.sleep(0.05)
    workers = children(proc.pid)
    assert len(workers) == 1, workers
    return workers


def _ended(proc: subprocess.Popen, workers: list[int]) -> tuple[int, list[str]]:
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    deadline = time.monotonic() + 10
    while any(map(alive, workers)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [pid for pid in workers if alive(pid)] == []
    return proc.returncode, err.strip().splitlines()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_a_killed_data_worker_is_one_line(tiny, tmp_path, sig):
    # Main: "RuntimeError: DataLoader worker (pid(s) N) exited unexpectedly" as a traceback.
    out = tmp_path / "run"
    proc = _train_process(tiny, out)
    workers = _started(proc, out)
    os.kill(workers[0], sig)
    code, lines = _ended(proc, workers)
    assert code == 1 and len(lines) == 1, lines
    assert lines[0].startswith(f"Error: {out}: a data worker process died at step "), lines[0]
    assert f"{out / LAST} is kept; --resume continues from it" in lines[0]
    assert leftovers(out) == []  # the lock is gone


@pytest.mark.slow
def test_sigterm_is_one_line_and_removes_the_lock(tiny, tmp_path):
    # Main: exit -15 (killed by the signal), nothing said, .lock left behind.
    out = tmp_path / "run"
    proc = _train_process(tiny, out)
    workers = _started(proc, out)
    proc.send_signal(signal.SIGTERM)
    code, lines = _ended(proc, workers)
    assert code == 128 + signal.SIGTERM, lines
    assert lines == [f"stereonet train: terminated (SIGTERM); {out / LAST} is kept, --resume continues from it"]
    assert leftovers(out) == []
    resumed = CliRunner().invoke(main, _args(tiny, out, "--steps", "1", "--workers", "0", "--resume"))
    assert resumed.exit_code == 0, resumed.output  # no lock in the way


def test_a_run_refused_at_the_start_leaves_no_out(tiny, tmp_path):
    # Main: an empty --out stayed behind.
    out = tmp_path / "new" / "run"
    result = CliRunner().invoke(main, _args(tiny, out, "--steps", "1", "--workers", "0", "--crop", "7x5"))
    assert result.exit_code == 1 and "the network needs at least" in result.output, result.output
    assert not (tmp_path / "new").exists()
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    result = CliRunner().invoke(main, _args(tiny, out, "--steps", "1", "--workers", "0", "--init", str(bad)))
    assert result.exit_code == 1 and "bad.pt" in result.output, result.output
    assert not (tmp_path / "new").exists()


def test_the_out_of_another_program_is_named_as_such(tiny, tmp_path):
    # Main: "holds a stereonet run (last.pt)" for a qseg-train fit's folder.
    fit = tmp_path / "fit"
    fit.mkdir()
    for name in ("last.pt", "best.pt", "train.csv", "config.json"):
        (fit / name).write_bytes(b"x")
    result = CliRunner().invoke(main, _args(tiny, fit, "--steps", "1", "--workers", "0"))
    assert result.exit_code == 1, result.output
    assert result.output.strip() == (f"Error: {fit}: holds a qseg-train fit run (best.pt, config.json, train.csv), "
                                     "not a stereonet training run; choose another --out")
    result = CliRunner().invoke(main, _args(tiny, fit, "--steps", "1", "--workers", "0", "--resume"))
    assert "holds a qseg-train fit run" in result.output, result.output
