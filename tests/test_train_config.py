"""Trainer config: TOML + overrides into frozen, validated dataclasses."""

from __future__ import annotations

import dataclasses

import pytest

from train.config import ModelConfig
from train.errors import TrainConfigError
from train.fit_config import FitConfig, load_fit_config, parse_overrides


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


@pytest.mark.parametrize("override, match", [
    ("optim.lr=-1", "optim.lr=-1"),
    ("run.epochs=1.5", "run.epochs"),
    ("run.amp=3", "run.amp"),
    ("data.nope=1", "data.nope"),
    ("nosection.x=1", "nosection"),
    ("model.arch=tiny", "model.arch"),
    ("optim.schedule=linear", "optim.schedule"),
    ("justtext", "SECTION.KEY=VALUE"),
])
def test_bad_values_name_the_key(override, match):
    with pytest.raises(TrainConfigError, match=match):
        load_fit_config(None, [override])


def test_bad_files(tmp_path):
    with pytest.raises(TrainConfigError, match="not found"):
        load_fit_config(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[data\n")
    with pytest.raises(TrainConfigError, match="bad.toml: not valid TOML"):
        load_fit_config(bad)


def test_parse_overrides_values():
    got = parse_overrides(["a.b=1", "a.c=true", "d.e=some/path", "d.f=\"quoted\""])
    assert got == {"a": {"b": 1, "c": True}, "d": {"e": "some/path", "f": "quoted"}}
