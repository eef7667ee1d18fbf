"""Trainer config: TOML + overrides into frozen, validated dataclasses."""

from __future__ import annotations

import dataclasses

import pytest

from pipeline.base.errors import ConfigFileError
from train.config import ModelConfig
from train.errors import TrainConfigError
from train.fit_config import FitConfig, load_fit_config


def test_defaults_and_overrides_typed():
    cfg = load_fit_config(None, ["data.shards=data/a", "model.arch=dense", "model.encoder=resnet50",
                                 "optim.lr=3e-4", "run.epochs=2", "run.amp=false", "optim.betas=[0.8, 0.9]"])
    assert cfg.data.shards == ("data/a",)
    assert isinstance(cfg.model, ModelConfig) and cfg.model.arch == "dense" and cfg.model.encoder == "resnet50"
    assert cfg.optim.lr == pytest.approx(3e-4) and cfg.optim.betas == (0.8, 0.9)
    assert cfg.run.epochs == 2 and cfg.run.amp is False
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.run.epochs = 3


def test_toml_file_then_overrides_win(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[data]\nshards = ["x", "y"]\nbatch_size = 4\n[optim]\nlr = 1\n[run]\nepochs = 5\n')
    cfg = load_fit_config(path, ["run.epochs=7"])
    assert cfg.data.shards == ("x", "y") and cfg.data.batch_size == 4
    assert cfg.optim.lr == 1.0 and isinstance(cfg.optim.lr, float)
    assert cfg.run.epochs == 7


def test_round_trip_through_dict():
    cfg = load_fit_config(None, ["data.shards=a,b", "model.decoder_channels=[32, 16, 16, 8, 8, 8]"])
    again = FitConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.model.decoder_channels == (32, 16, 16, 8, 8, 8)


# Out of range: the trainer's own TrainConfigError; not a key or not the key's type: the shared
# machinery's ConfigFileError (pipeline.base.config_overrides).
@pytest.mark.parametrize("override, error, match", [
    ("optim.lr=-1", TrainConfigError, "optim.lr=-1"),
    ("run.epochs=1.5", ConfigFileError, "run.epochs"),
    ("run.amp=3", ConfigFileError, "run.amp"),
    ("data.nope=1", ConfigFileError, "data.nope"),
    ("nosection.x=1", ConfigFileError, "nosection"),
    ("model.arch=tiny", TrainConfigError, "model.arch"),
    ("optim.schedule=linear", TrainConfigError, "optim.schedule"),
    ("run.device=cpu:1", TrainConfigError, "run.device='cpu:1'.*auto, cpu, cuda or cuda:N"),
    ("run.device=banana", TrainConfigError, "run.device"),
    ("justtext", ConfigFileError, "SECTION.KEY=VALUE"),
])
def test_bad_values_name_the_key(override, error, match):
    with pytest.raises(error, match=match):
        load_fit_config(None, [override])


@pytest.mark.parametrize("device", ["auto", "cpu", "cuda", "cuda:1", "CUDA:0"])
def test_run_device_takes_every_name_the_device_flag_takes(device):
    """run.device is checked by the same spelling rule as --device (pipeline.base.devices): whether the
    GPU exists is asked only when training starts, where the one-line DeviceError names it."""
    assert load_fit_config(None, [f"run.device={device}"]).run.device == device
