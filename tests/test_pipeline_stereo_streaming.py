"""Streaming stereo training: frames read when sampled, any sizes, proxies cached, exact resume,
runs that refuse to clobber each other, one-line errors, torchrun."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import pipeline.depth.proxy_cache as proxy_module
import pipeline.depth.training as train_module
from labels.errors import FrameError
from pipeline.cli import main
from pipeline.base.errors import StereoCheckpointError
from pipeline.depth.proxy_cache import ProxyCache
from pipeline.base.run_lock import RunLocked, hold_run_lock
from pipeline.depth.checkpoint import export_checkpoint, load_model, read_checkpoint, save_checkpoint
from pipeline.depth.training_data import FrameListSource, ManifestSource, draw_batch, step_generator
from pipeline.depth.training import LAST, LOCK, StereoRunError, TrainConfig, plan_crop, train
from stereonet.model import build_model
from stereonet.objective import LossConfig
from stereonet.proxy import proxy_disparities
from stereonet.sgbm import SgbmConfig

from _stereonet_helpers import make_frame, small_config

QUIET = dict(show_progress=False, log=lambda s: None, warn=lambda s: None)
TINY_MODEL_TOML = """[model]
max_disparity = 32
feature_channels = 8
tower_blocks = 1
cost_channels = 8
cost_layers = 1
refine_channels = [8, 8, 8]
refine_dilations = [1, 2]
"""


def _cfg(**kw) -> TrainConfig:
    base = dict(steps=4, batch_size=2, crop=(32, 64), checkpoint_every=2, log_every=1, workers=0)
    return TrainConfig(**{**base, **kw})


def _frames(sizes=((48, 96), (48, 96), (48, 96))):
    return [make_frame(h, w, seed=s, d_far=2, d_near=10, boxes=1) for s, (h, w) in enumerate(sizes)]


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return read_checkpoint(path)["state_dict"]


def _equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


class CountingManifest:
    """A manifest stand-in: frames made on demand, every load counted, frame 1 unreadable."""

    def __init__(self, frames, bad=()):
        import pandas as pd

        self.frames, self.bad, self.loads = frames, set(bad), []
        self.rows = pd.DataFrame({"frame_id": [f.frame_id for f in frames],
                                  "height": [f.left.shape[0] for f in frames],
                                  "width": [f.left.shape[1] for f in frames],
                                  "has_gt": [f.gt_disparity is not None for f in frames]})

    def load_frame(self, i):
        self.loads.append(i)
        if i in self.bad:
            raise FrameError(f"/root/{self.frames[i].frame_id}.png: truncated PNG")
        return self.frames[i]


def test_manifest_source_reads_only_the_sampled_frames_and_skips_unreadable_ones():
    man = CountingManifest(_frames(), bad={1})
    source = ManifestSource(man, [0, 1, 2])
    assert source.sizes() == [(48, 96)] and source.gt_count() == 3 and man.loads == []  # nothing read up front
    batch = draw_batch(source, 4, (32, 64), 0.5, step_generator(0, 0))
    good = [i for i in man.loads if i != 1]
    assert len(good) == 4 and batch["left"].shape == (4, 3, 32, 64)
    assert [name for name, _ in batch["skipped"]] == [man.frames[1].frame_id] * man.loads.count(1)


def test_too_many_unreadable_frames_stop_the_run_with_their_list(tmp_path):
    source = ManifestSource(CountingManifest(_frames(), bad={0, 1}), [0, 1, 2])
    with pytest.raises(StereoRunError, match=r"2 unreadable training frames .*max_bad_frames=1.*truncated PNG"):
        train(source, tmp_path / "run", _cfg(steps=50, max_bad_frames=1), small_config(), LossConfig(), {}, **QUIET)
    warned = []
    train(source, tmp_path / "ok", _cfg(steps=8, max_bad_frames=5), small_config(), LossConfig(), {},
          show_progress=False, log=lambda s: None, warn=warned.append)
    assert sorted(warned) == sorted(f"skipped unreadable frame test_{i:06d}: /root/test_{i:06d}.png: truncated PNG"
                                    for i in (0, 1))


def test_mixed_frame_sizes_train_together_and_the_crop_fits_the_smallest(tmp_path):
    source = FrameListSource(_frames(((48, 96), (40, 120), (56, 80))))
    warned = []
    final = train(source, tmp_path / "run", _cfg(crop=(48, 96)), small_config(), LossConfig(), {},
                  show_progress=False, log=lambda s: None, warn=warned.append)
    payload = read_checkpoint(final)
    assert payload["crop_used"] == [40, 80] and payload["frame_sizes"] == [[40, 120], [48, 96], [56, 80]]
    assert warned == ["crop 96x48 does not fit the smallest frame (80x40) in multiples of 8 px: using 80x40"]


def test_the_crop_plan_refuses_crops_the_network_cannot_use():
    assert plan_crop((160, 512), [(375, 1242), (370, 1224)], 8) == ((160, 512), None)
    with pytest.raises(StereoRunError, match=r"crop 7x5 .* gives 0x0; the network needs at least 32x32"):
        plan_crop((5, 7), [(375, 1242)], 8)


def test_workers_do_not_change_the_weights(tmp_path):
    torch.set_num_threads(1)
    source = FrameListSource(_frames())
    runs = [train(source, tmp_path / f"w{n}", _cfg(steps=3, workers=n), small_config(), LossConfig(), {}, **QUIET)
            for n in (0, 2)]
    assert _equal(*(_weights(p) for p in runs))


_WORKERS_AFTER_OPENCV = """
import sys
from pathlib import Path
import cv2
import numpy as np
sys.path.insert(0, sys.argv[2])
from test_pipeline_stereo_streaming import QUIET, _cfg, _frames
from _stereonet_helpers import small_config
from pipeline.depth.training import train
from pipeline.depth.training_data import FrameListSource
from stereonet.objective import LossConfig
cv2.setNumThreads(2)
for _ in range(5):  # the parent's OpenCV pool has run on 2 threads before the workers fork
    cv2.GaussianBlur(np.random.rand(1000, 1000).astype(np.float32), (0, 0), 3)
train(FrameListSource(_frames()), Path(sys.argv[1]), _cfg(steps=2, workers=2), small_config(), LossConfig(), {},
      **QUIET)
assert cv2.getNumThreads() == 2  # the parent's count is back
print("trained")
"""


def test_data_workers_start_after_the_parent_ran_opencv_on_several_threads(tmp_path):
    # A forked worker that set OpenCV's thread count waited forever on the parent's pool threads.
    proc = subprocess.run([sys.executable, "-c", _WORKERS_AFTER_OPENCV, str(tmp_path / "run"),
                           str(Path(__file__).resolve().parent)], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0 and "trained" in proc.stdout, proc.stderr[-2000:]


def test_a_run_resumed_after_a_crash_ends_bit_identical_to_an_uninterrupted_one(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    source = FrameListSource(_frames())
    cfg = _cfg(steps=6, checkpoint_every=2, flip_prob=0.5)
    whole = train(source, tmp_path / "whole", cfg, small_config(), LossConfig(), {}, **QUIET)
    real, calls = train_module.compute_loss, {"n": 0}

    def crash_at_step_5(*args):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt  # what a kill leaves: last.pt at step 4, nothing after it
        return real(*args)

    monkeypatch.setattr(train_module, "compute_loss", crash_at_step_5)
    with pytest.raises(KeyboardInterrupt):
        train(source, tmp_path / "cut", cfg, small_config(), LossConfig(), {}, **QUIET)
    monkeypatch.setattr(train_module, "compute_loss", real)
    assert read_checkpoint(tmp_path / "cut" / LAST)["step"] == 4
    resumed = train(source, tmp_path / "cut", cfg, small_config(), LossConfig(), {}, resume=True, **QUIET)
    assert _equal(_weights(whole), _weights(resumed))
    assert (tmp_path / "cut" / "loss.csv").read_text().count("\n") == 7  # header + 6 steps, none twice


def test_a_finished_run_is_not_overwritten(tmp_path):
    source, out = FrameListSource(_frames()), tmp_path / "run"
    train(source, out, _cfg(), small_config(), LossConfig(), {}, **QUIET)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(StereoRunError, match=r"holds a stereonet run \(last.pt, stereonet.pt\); pass --resume"):
        train(source, out, _cfg(steps=1), small_config(), LossConfig(), {}, **QUIET)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    with pytest.raises(StereoRunError, match="nothing to resume"):
        train(source, tmp_path / "empty", _cfg(), small_config(), LossConfig(), {}, resume=True, **QUIET)


def test_a_second_run_on_one_out_is_refused_while_the_first_holds_it(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    with hold_run_lock(out, LOCK, what="stereonet training run"):
        with pytest.raises(RunLocked, match="another stereonet training run is writing here"):
            train(FrameListSource(_frames()), out, _cfg(), small_config(), LossConfig(), {}, **QUIET)
    assert not (out / LAST).exists()


def test_runs_that_cannot_work_are_refused_before_any_work(tmp_path):
    no_gt = FrameListSource([make_frame(48, 96, seed=0, with_gt=False)])
    with pytest.raises(StereoRunError, match="--supervision gt, but none of the 1 training frames has GT"):
        train(no_gt, tmp_path / "a", _cfg(supervision="gt"), small_config(), LossConfig(supervised=1.0), {}, **QUIET)
    wide = small_config().__class__(**{**small_config().to_dict(), "max_disparity": 100000,
                                       "refine_channels": (8, 8, 8), "refine_dilations": (1, 2)})
    with pytest.raises(StereoRunError, match=r"max_disparity 100000 px is more than twice .* \(96 px\)"):
        train(FrameListSource(_frames()), tmp_path / "b", _cfg(), wide, LossConfig(), {}, **QUIET)
    with pytest.raises(StereoRunError, match="--init .* with --resume"):
        train(FrameListSource(_frames()), tmp_path / "c", _cfg(), small_config(), LossConfig(), {}, resume=True,
              init=tmp_path / "x.pt", **QUIET)
    assert not any((tmp_path / n).exists() for n in "abc")


def test_the_proxy_cache_is_lossless_reused_and_keyed_by_pixels_and_config(tmp_path, monkeypatch):
    frame = make_frame(48, 96, seed=1, d_far=3, d_near=8, boxes=1)
    cfg = SgbmConfig(num_disparities=32)
    exact = np.stack(proxy_disparities(frame.left, frame.right, cfg))
    calls = []
    real = proxy_module.proxy_disparities
    monkeypatch.setattr(proxy_module, "proxy_disparities", lambda *a: calls.append(1) or real(*a))
    cache = ProxyCache(tmp_path / "cache", cfg)
    first = cache.get(frame.left, frame.right)
    again = ProxyCache(tmp_path / "cache", cfg).get(frame.left, frame.right)
    np.testing.assert_array_equal(first, exact)
    np.testing.assert_array_equal(again, exact)
    assert len(calls) == 1 and len(list((tmp_path / "cache").rglob("*.png"))) == 1
    ProxyCache(tmp_path / "cache", SgbmConfig(num_disparities=16)).get(frame.left, frame.right)
    darker = (frame.left // 2).astype(np.uint8)
    cache.get(darker, frame.right)
    assert len(calls) == 3 and len(list((tmp_path / "cache").rglob("*.png"))) == 3
    np.testing.assert_array_equal(ProxyCache(None, cfg).get(frame.left, frame.right), exact)


def test_a_failed_checkpoint_write_is_one_line_and_keeps_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    save_checkpoint(path, build_model(small_config()), step=1)
    before = path.read_bytes()

    def full_disk(obj, f):
        f.write(b"PK\x03\x04 partial")
        raise RuntimeError("[enforce fail at inline_container.cc:664] . unexpected pos 64 vs 0")

    monkeypatch.setattr(torch, "save", full_disk)
    # Issue 31: torch's "[enforce fail at inline_container.cc:664] . unexpected pos" is not the user's to read.
    with pytest.raises(StereoCheckpointError, match=r"last.pt: could not write the checkpoint \(write failed: disk full, "
                                                    r"a file-size limit or a file system error\); the previous file"):
        save_checkpoint(path, build_model(small_config()), step=2)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]


def test_export_keeps_the_network_and_drops_what_only_a_resume_needs(tmp_path):
    src = tmp_path / "run.pt"
    save_checkpoint(src, build_model(small_config()), step=7, optimizer={"state": {}}, elapsed_s=12.5)
    export_checkpoint(src, tmp_path / "a.pt")
    export_checkpoint(src, tmp_path / "b.pt")
    payload = read_checkpoint(tmp_path / "a.pt")
    assert "optimizer" not in payload and "elapsed_s" not in payload and payload["exported_from"]["step"] == 7
    assert _equal(payload["state_dict"], read_checkpoint(src)["state_dict"])
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()
    load_model(tmp_path / "a.pt")


def _cli_train(root: Path, out: Path, toml: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "pipeline.cli", "stereonet", "train", str(root), "--out", str(out), "--split", "all",
            "--crop", "64x32", "--batch-size", "2", "--config", str(toml), "--threads", "1", "--no-progress", *extra]


@pytest.fixture
def tiny_root(tmp_path) -> tuple[Path, Path]:
    root = tmp_path / "synth"
    res = CliRunner().invoke(main, ["synth", str(root), "--frames", "3", "--size", "160x64", "--seed", "0"])
    assert res.exit_code == 0, res.output
    toml = tmp_path / "tiny.toml"
    toml.write_text(TINY_MODEL_TOML)
    return root, toml


def test_cli_refuses_init_with_resume_and_a_clobbering_run(tiny_root, tmp_path):
    root, toml = tiny_root
    base = ["stereonet", "train", str(root), "--out", str(tmp_path / "run"), "--split", "all", "--crop", "64x32",
            "--batch-size", "1", "--config", str(toml), "--no-progress", "--set", "train.workers=0"]
    res = CliRunner().invoke(main, base + ["--steps", "1"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(main, base + ["--steps", "1"])
    assert res.exit_code == 1 and "holds a stereonet run" in res.output and "Traceback" not in res.output
    res = CliRunner().invoke(main, base + ["--resume", "--init", str(tmp_path / "run" / "stereonet.pt")])
    assert res.exit_code == 2 and "give one of them" in res.output
    res = CliRunner().invoke(main, base + ["--crop", "7x5", "--steps", "1"] + ["--out", str(tmp_path / "small")])
    assert res.exit_code == 1 and "the network needs at least 32x32 px" in res.output


@pytest.mark.slow
def test_kill_9_then_resume_gives_the_weights_of_an_uninterrupted_run(tiny_root, tmp_path):
    root, toml = tiny_root
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    flags = ("--steps", "300", "--set", "train.checkpoint_every=5", "--workers", "1", "--supervision", "sgbm")
    whole = subprocess.run(_cli_train(root, tmp_path / "whole", toml, *flags), env=env, capture_output=True, text=True)
    assert whole.returncode == 0, whole.stderr[-2000:]
    cut = tmp_path / "cut"
    proc = subprocess.Popen(_cli_train(root, cut, toml, *flags), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while not (cut / LAST).exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)  # the trainer and its data worker, as a scheduler would
    proc.wait()
    step = read_checkpoint(cut / LAST)["step"]
    assert 0 < step < 300 and not (cut / "stereonet.pt").exists()
    resumed = subprocess.run(_cli_train(root, cut, toml, *flags, "--resume"), env=env, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert _equal(_weights(tmp_path / "whole" / "stereonet.pt"), _weights(cut / "stereonet.pt"))


@pytest.mark.slow
def test_two_process_gloo_stereo_training(tiny_root, tmp_path):
    root, toml = tiny_root
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           *_cli_train(root, out, toml, "--steps", "4", "--workers", "0", "--set", "train.log_every=1")[1:]]
    proc = subprocess.run(cmd, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    payload = read_checkpoint(out / "stereonet.pt")
    assert payload["world_size"] == 2 and payload["step"] == 4
    assert proc.stdout.count("checkpoint:") == 1  # only rank 0 reports and writes
    assert sorted(p.name for p in out.iterdir()) == ["last.pt", "loss.csv", "stereonet.pt"]
    assert [line.split(",")[0] for line in (out / "loss.csv").read_text().splitlines()] == ["step", "1", "2", "3", "4"]
