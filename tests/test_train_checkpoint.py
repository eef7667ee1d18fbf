"""Checkpoint I/O: safe loading, round trip, and clear errors for bad files."""

from __future__ import annotations

import pytest
import torch

from train.checkpoint import CheckpointError, load_checkpoint, load_model_weights, save_checkpoint
from train.fit_config import load_fit_config
from train.model import build_model

SMALL = ["model.decoder_channels=[16, 8, 8, 8, 8, 8]", "model.stem_channels=4"]


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    cfg = load_fit_config(None, SMALL)
    torch.manual_seed(0)
    model = build_model(cfg.model)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    path = tmp_path_factory.mktemp("ckpt") / "last.pt"
    save_checkpoint(path, config=cfg.to_dict(), model=model, optimizer=opt, step=7, epoch=1, batch_in_epoch=3,
                    metrics={"loss": 0.5})
    return path, cfg, model


def test_round_trip_with_weights_only(saved):
    path, cfg, model = saved
    raw = torch.load(path, weights_only=True)
    assert raw["step"] == 7 and raw["batch_in_epoch"] == 3 and raw["metrics"] == {"loss": 0.5}
    ckpt = load_checkpoint(path)
    assert ckpt.fit_config() == cfg
    rebuilt = build_model(ckpt.fit_config().model)
    load_model_weights(rebuilt, ckpt)
    for (k, a), b in zip(model.state_dict().items(), rebuilt.state_dict().values()):
        assert torch.equal(a, b), k
    assert not list(path.parent.glob("*.tmp"))


def _missing(good, tmp_path):
    return tmp_path / "none.pt"


def _cut(good, tmp_path):
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    return cut


def _foreign(good, tmp_path):
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    return tmp_path / "foreign.pt"


@pytest.mark.parametrize("make_bad, match", [(_missing, "no such checkpoint"),
                                             (_cut, "cut.pt: unreadable checkpoint"),
                                             (_foreign, "not a qseg-train checkpoint")])
def test_missing_truncated_foreign(saved, tmp_path, make_bad, match):
    with pytest.raises(CheckpointError, match=match):
        load_checkpoint(make_bad(saved[0], tmp_path))


def test_mismatched_model(saved):
    path, _, _ = saved
    other = build_model(load_fit_config(None, ["model.decoder_channels=[16, 8, 8, 8, 8, 16]",
                                               "model.stem_channels=4"]).model)
    with pytest.raises(CheckpointError, match="weights do not fit the model.*shape"):
        load_model_weights(other, load_checkpoint(path))


def test_both_trainers_write_the_shared_header(saved, tmp_path):
    from _stereonet_helpers import small_config
    from pipeline.base.checkpoint_header import HEADER_KEYS, WEIGHTS_KEY
    from pipeline.depth.checkpoint import save_checkpoint as save_stereonet
    from stereonet.model import build_model as build_stereonet

    save_stereonet(tmp_path / "s.pt", build_stereonet(small_config()))
    for path in (saved[0], tmp_path / "s.pt"):
        raw = torch.load(path, weights_only=True)
        assert set(HEADER_KEYS) | {WEIGHTS_KEY, "tensor_sha256"} <= set(raw), path.name


def test_a_checkpoint_with_the_old_key_names_still_loads(saved, tmp_path):
    """Before the header was shared, qseg-train wrote `version` and `model` (now `format_version`
    and `state_dict`); such a file, checksum and all, loads as before."""
    from pipeline.base.tensor_checksum import CHECKSUM_KEY, tensor_checksum

    path, cfg, model = saved
    raw = torch.load(path, weights_only=True)
    old = {("version" if k == "format_version" else "model" if k == "state_dict" else k): v
           for k, v in raw.items() if k != CHECKSUM_KEY}
    old[CHECKSUM_KEY] = tensor_checksum(old)
    torch.save(old, tmp_path / "old.pt")
    ckpt = load_checkpoint(tmp_path / "old.pt")
    rebuilt = build_model(ckpt.fit_config().model)
    load_model_weights(rebuilt, ckpt)
    assert ckpt.step == 7 and all(torch.equal(a, b) for a, b in zip(model.state_dict().values(),
                                                                     rebuilt.state_dict().values()))
