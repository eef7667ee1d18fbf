"""Faults in `qseg-train`: non-finite numbers, short runs, shards and checkpoints that changed on
disk, dying workers, full disks and killed saves.  Each one must end in one line (no traceback),
and no checkpoint on disk may ever hold a non-finite tensor.  Issue 11, section 3."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal

import h5py
import pytest
import torch
from click.testing import CliRunner

from pipeline.shards.store import ShardReader, index_entry, read_index, write_index
from pipeline.base.tensor_checksum import CHECKSUM_KEY
import train.checkpoint as checkpoint_module
import train.trainer as trainer
from tests._faults_helpers import flip_tensor_byte, one_line_error
from tests._train_helpers import fast_overrides, make_train_shards, set_args
from train.checkpoint import CheckpointError, NonFiniteCheckpoint, load_checkpoint, save_checkpoint
from train.cli import main
from train.data import ShardDataError, ShardDataset
from pipeline.base.errors import ConfigFileError
from train.errors import TrainConfigError
from train.fit_config import load_fit_config
from train.model import build_model


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    """10 frames of 64x64: 8 train (4 steps of batch 2 per epoch), 2 val."""
    return make_train_shards(tmp_path_factory.mktemp("shards"), frames=10, height=64, width=64, val_every=5)


@pytest.fixture(scope="module")
def checkpoint(shards, tmp_path_factory):
    """An untrained checkpoint of the tiny test model (eval needs no trained weights to fail)."""
    cfg = load_fit_config(None, fast_overrides(shards))
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "model.pt"
    save_checkpoint(path, config=cfg.to_dict(), model=build_model(cfg.model), step=0, epoch=0, batch_in_epoch=0)
    return path


def _invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _fit(out, overrides, *extra):
    return _invoke("fit", *set_args(overrides), "--out", out, "--no-progress", *extra)



def _all_finite(path) -> bool:
    raw = load_checkpoint(path).raw
    tensors = list(raw["state_dict"].values())
    tensors += [t for s in raw["optimizer"].get("state", {}).values() for t in s.values() if torch.is_tensor(t)]
    return all(bool(torch.isfinite(t).all()) for t in tensors if t.is_floating_point())


def _strict_json(text: str):
    def refuse(name):
        raise AssertionError(f"bare {name} in JSON output")
    return json.loads(text, parse_constant=refuse)


# -- numerics -------------------------------------------------------------------------------------

@pytest.mark.parametrize("override, key", [("optim.lr=inf", "optim.lr"), ("optim.lr=nan", "optim.lr"),
                                           ("optim.weight_decay=inf", "optim.weight_decay"),
                                           ("optim.betas=[0.9, nan]", "optim.betas"),
                                           ("model.level_weights=[1, 1, 1, 1, 1, inf]", "model.level_weights")])
def test_non_finite_config_values_are_refused(override, key):
    # --set values are refused while typed (ConfigFileError), dict values by the section (TrainConfigError)
    with pytest.raises((ConfigFileError, TrainConfigError), match=f"{key}=.*finite"):
        load_fit_config(None, [override])


def test_lr_inf_on_the_command_line_writes_nothing(shards, tmp_path):
    out = tmp_path / "run"
    result = _fit(out, fast_overrides(shards, optim__lr="inf", run__checkpoint_every=1))
    one_line_error(result, "optim.lr=inf: must be a finite number")
    assert not (out / "last.pt").exists() and not (out / "best.pt").exists()


def test_weights_that_turn_non_finite_are_never_saved(shards, tmp_path, monkeypatch):
    """The loss of step 2 is still finite, but its update (lr = inf) leaves NaN weights: the save
    after step 2 is refused and last.pt stays the (finite) step-1 checkpoint."""
    real = trainer.lr_at
    monkeypatch.setattr(trainer, "lr_at", lambda step, optim, horizon: float("inf") if step == 1 else
                        real(step, optim, horizon))
    out = tmp_path / "run"
    result = _fit(out, fast_overrides(shards, run__checkpoint_every=1))
    one_line_error(result, "non-finite values in /model/", "at step 2", "last good checkpoint")
    assert load_checkpoint(out / "last.pt").step == 1 and _all_finite(out / "last.pt")
    assert not (out / "best.pt").exists()


def test_save_checkpoint_refuses_non_finite_tensors(tmp_path):
    cfg = load_fit_config(None, ["model.decoder_channels=8,8,8,8,8,8", "model.stem_channels=4"])
    model = build_model(cfg.model)
    with torch.no_grad():
        next(model.parameters())[0] = float("nan")
    with pytest.raises(NonFiniteCheckpoint, match="x.pt: not saved, non-finite values in /model/"):
        save_checkpoint(tmp_path / "x.pt", config=cfg.to_dict(), model=model, step=1, epoch=0, batch_in_epoch=0)
    assert list(tmp_path.iterdir()) == []


def test_non_finite_validation_loss_stops_the_run(shards, tmp_path, monkeypatch):
    real = trainer.quadtree_loss

    def nan_in_validation(output, targets, weights):
        total, per_level = real(output, targets, weights)
        return (total if torch.is_grad_enabled() else total * float("nan")), per_level

    monkeypatch.setattr(trainer, "quadtree_loss", nan_in_validation)
    out = tmp_path / "run"
    result = _fit(out, fast_overrides(shards, run__epochs=2))
    one_line_error(result, "validation loss is nan at step 4")
    assert not (out / "best.pt").exists() and not (out / "summary.json").exists()


# -- a run always ends validated, and says so in strict JSON --------------------------------------

def test_max_steps_inside_the_first_epoch_still_validates(shards, tmp_path):
    out = tmp_path / "run"
    result = _fit(out, fast_overrides(shards, run__max_steps=2), "--json")
    assert result.exit_code == 0, result.output
    summary = _strict_json((out / "summary.json").read_text())
    assert summary["step"] == 2 and 0 <= summary["best_val_miou"] <= 1
    assert summary["last_val"]["step"] == 2
    best = load_checkpoint(out / "best.pt")
    assert best.step == 2 and best.raw["metrics"]["best_miou"] == pytest.approx(summary["best_val_miou"])
    assert load_checkpoint(out / "last.pt").raw["batch_in_epoch"] == 2  # --resume goes on from batch 2


def test_a_run_without_validation_frames_reports_none(tmp_path):
    shards = make_train_shards(tmp_path / "shards", frames=4, height=64, width=64, val_every=100)
    out = tmp_path / "run"
    result = _fit(out, fast_overrides(shards, run__max_steps=1))
    assert result.exit_code == 0, result.output
    assert "no validation" in result.output and "-100.0%" not in result.output
    assert _strict_json((out / "summary.json").read_text())["best_val_miou"] is None


# -- shards that are not what their index says ----------------------------------------------------

@pytest.fixture
def replaced(shards, tmp_path):
    """A copy of the shards whose second file was replaced by another labelling run's."""
    copy = tmp_path / "replaced"
    shutil.copytree(shards, copy)
    other = make_train_shards(tmp_path / "other", frames=10, height=64, width=64, val_every=5, seed=7)
    shutil.copyfile(other / "shard-00001.h5", copy / "shard-00001.h5")
    return copy


def test_fit_and_eval_refuse_a_replaced_shard(replaced, checkpoint, tmp_path):
    result = _fit(tmp_path / "run", fast_overrides(replaced, run__max_steps=1))
    one_line_error(result, "shard-00001.h5", "bytes, the index says")  # the size differs: no hashing needed
    assert not (tmp_path / "run" / "last.pt").exists()
    result = _invoke("eval", checkpoint, "--shards", replaced)
    one_line_error(result, "shard-00001.h5", "bytes, the index says")


def test_an_index_without_sizes_is_checked_by_sha256(replaced, checkpoint, tmp_path):
    index = read_index(replaced)
    for entry in index["shards"]:
        del entry["bytes"]  # as indexes written before the size was recorded
    write_index(replaced, index)
    result = _invoke("eval", checkpoint, "--shards", replaced)
    one_line_error(result, "shard-00001.h5", "sha256", "differs from the index")
    result = _fit(tmp_path / "run", fast_overrides(replaced, run__max_steps=1))
    one_line_error(result, "shard-00001.h5", "sha256", "differs from the index")


def _flip_image_chunk(path, frame: int) -> None:
    """Flip one byte inside the stored (compressed, fletcher32) image chunk of `frame`."""
    with h5py.File(path, "r") as f:
        info = f["image"].id.get_chunk_info_by_coord((frame, 0, 0, 0))
    data = bytearray(path.read_bytes())
    data[info.byte_offset + info.size // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _reindex(directory) -> None:
    """Rewrite index.json to match the files (what a buggy resume used to do to a corrupt shard)."""
    index = read_index(directory)
    index["shards"] = [index_entry(directory / e["file"]) for e in index["shards"]]
    write_index(directory, index)


def test_a_corrupt_byte_names_shard_frame_and_dataset(shards, tmp_path):
    copy = tmp_path / "corrupt"
    shutil.copytree(shards, copy)
    shard = copy / "shard-00000.h5"
    frame_id = ShardReader(shard).frame_ids[1]
    _flip_image_chunk(shard, 1)
    dataset = ShardDataset([copy], "train")
    with pytest.raises(ShardDataError, match=f"shard-00000.h5: frame 1 \\({frame_id}\\), dataset image: cannot read"):
        dataset[1]
    _reindex(copy)  # get past the index check: the read itself must name the damage
    result = _fit(tmp_path / "run", fast_overrides(copy, data__num_workers=1, data__hflip=0, run__max_steps=4))
    one_line_error(result, "shard-00000.h5: frame 1", "dataset image")


def test_shards_with_other_levels_than_the_model(checkpoint, tmp_path):
    five = make_train_shards(tmp_path / "five", frames=6, height=64, width=64, val_every=3, num_levels=5)
    result = _fit(tmp_path / "run", fast_overrides(five, run__max_steps=1))
    one_line_error(result, str(five), "shards have 5 quadtree levels", "model.num_levels=6")
    result = _invoke("eval", checkpoint, "--shards", five)
    one_line_error(result, str(five), "shards have 5 quadtree levels", "model.num_levels=6")


# -- dying workers, full disks, killed saves ------------------------------------------------------

def test_a_killed_loader_worker_is_one_line(shards, tmp_path, monkeypatch):
    parent, real = os.getpid(), ShardDataset.__getitem__

    def killed_in_worker(self, key):
        if os.getpid() != parent:  # what the out-of-memory killer does to a worker
            os.kill(os.getpid(), signal.SIGKILL)
        return real(self, key)

    monkeypatch.setattr(ShardDataset, "__getitem__", killed_in_worker)
    result = _fit(tmp_path / "run", fast_overrides(shards, data__num_workers=1, run__max_steps=2))
    one_line_error(result, "DataLoader worker", "data.num_workers")


def test_a_full_disk_while_saving_is_one_line(shards, tmp_path, monkeypatch):
    """torch.save under a file-size limit fails as on a full disk (its writer's RuntimeErrors)."""
    real = torch.save

    def save_on_full_disk(obj, f, *args, **kwargs):
        soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
        old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, hard))
        try:
            return real(obj, f, *args, **kwargs)
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
            signal.signal(signal.SIGXFSZ, old)

    monkeypatch.setattr(checkpoint_module.torch, "save", save_on_full_disk)
    out = tmp_path / "run"
    result = _fit(out, fast_overrides(shards, run__max_steps=1))
    one_line_error(result, f"{out / 'last.pt'}: cannot write checkpoint")
    assert not list(out.glob(".*.tmp")) and not (out / "last.pt").exists()


def test_temp_files_of_a_killed_save_are_removed_at_the_next_start(shards, tmp_path):
    out = tmp_path / "run"
    assert _fit(out, fast_overrides(shards, run__max_steps=1)).exit_code == 0
    stale = [out / ".last.pt.k1ll3d9x.tmp", out / ".best.pt.a8b7c6d5.tmp"]
    for p in stale:
        p.write_bytes(b"\0" * 1000)  # what kill -9 during torch.save leaves
    keep = out / "notes.tmp"
    keep.write_text("not ours")
    result = _fit(out, fast_overrides(shards, run__max_steps=2), "--resume")
    assert result.exit_code == 0, result.output
    assert "removed 2 temporary file(s)" in result.output
    assert not any(p.exists() for p in stale) and keep.exists()


# -- checkpoints carry a checksum of their tensors ------------------------------------------------


def test_a_flipped_byte_in_a_checkpoint_is_refused(checkpoint, shards, tmp_path):
    bad = tmp_path / "flipped.pt"
    shutil.copyfile(checkpoint, bad)
    weights = load_checkpoint(checkpoint).raw["state_dict"]
    flip_tensor_byte(bad, max(weights.values(), key=lambda t: t.numel()))
    torch.load(bad, weights_only=True)  # torch itself notices nothing
    with pytest.raises(CheckpointError, match="flipped.pt: checkpoint tensors do not match their stored checksum"):
        load_checkpoint(bad)
    one_line_error(_invoke("eval", bad, "--shards", shards), "flipped.pt", "checksum")


def test_a_checkpoint_from_before_checksums_loads_with_a_warning(checkpoint, tmp_path, capsys):
    old = tmp_path / "old.pt"
    raw = dict(load_checkpoint(checkpoint).raw)
    del raw[CHECKSUM_KEY]
    torch.save(raw, old)
    capsys.readouterr()
    assert load_checkpoint(old).step == 0
    assert "old.pt: no tensor_sha256" in capsys.readouterr().err


# --- issue 21 item 2: one fit per --out ------------------------------------------------------------

@pytest.mark.parametrize("resume", [False, True])
def test_a_second_fit_into_a_folder_in_use_is_refused_and_writes_nothing(shards, tmp_path, resume):
    from pipeline.base.run_lock import hold_run_lock
    out = tmp_path / "run"
    if resume:
        assert _fit(out, fast_overrides(shards, run__max_steps=1)).exit_code == 0
    before = {p.name: p.read_bytes() for p in out.glob("*") if p.is_file()} if out.exists() else {}
    out.mkdir(exist_ok=True)
    with hold_run_lock(out, what="qseg-train fit"):  # the first fit, still running
        result = _fit(out, fast_overrides(shards, run__max_steps=2), *(["--resume"] if resume else []))
        after = {p.name: p.read_bytes() for p in out.glob("*") if p.is_file() and p.name != ".lock"}
    one_line_error(result, str(out), "another qseg-train fit is writing here", f"pid {os.getpid()} on ")
    assert after == before  # main: both wrote train.csv / val.csv / last.pt
    assert _fit(out, fast_overrides(shards, run__max_steps=2), *(["--resume"] if resume else [])).exit_code == 0
    assert not (out / ".lock").exists()


def test_fit_refuses_a_set_key_given_twice(shards, tmp_path):
    # Issue 21 item 21: main trained with the last value.
    result = _fit(tmp_path / "run", fast_overrides(shards, run__max_steps=1) + ["optim.lr=0.1", "optim.lr=0.2"])
    one_line_error(result, "--set optim.lr given twice")
    assert not (tmp_path / "run").exists()
