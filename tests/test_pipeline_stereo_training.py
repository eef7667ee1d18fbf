"""Training: the loss goes down, checkpoints rebuild the model, resume, NaN stop, bad checkpoints."""

from __future__ import annotations

import csv
import dataclasses

import pytest
import torch
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.base.errors import CheckpointError, TrainingDiverged
from pipeline.depth.checkpoint import load_model, read_checkpoint, save_checkpoint
from pipeline.depth.training_data import FrameListSource, draw_batch
from pipeline.depth.training import TrainConfig, train
import pipeline.depth.training as train_module
from pipeline.base.tensor_checksum import CHECKSUM_KEY, tensor_checksum
from stereonet.losses import photometric_loss
from stereonet.model import build_model
from stereonet.objective import LossConfig, compute_loss
from stereonet.warp import mirror_swap

from _stereonet_helpers import make_frame, small_config


@pytest.fixture
def bank() -> FrameListSource:
    return FrameListSource([make_frame(48, 96, seed=s, d_far=2, d_near=10, boxes=1) for s in range(3)])


def _cfg(**kw) -> TrainConfig:
    base = dict(steps=4, minutes=None, batch_size=2, crop=(32, 64), checkpoint_every=2, log_every=1, workers=0)
    return TrainConfig(**{**base, **kw})


def test_mirror_swap_keeps_disparity_positive():
    frame = make_frame(32, 96, seed=1, d_far=6, d_near=6, boxes=0)  # constant disparity 6
    left = torch.from_numpy(frame.left).permute(2, 0, 1)[None].float() / 255
    right = torch.from_numpy(frame.right).permute(2, 0, 1)[None].float() / 255
    m_left, m_right = mirror_swap(left, right)
    six = torch.full((1, 1, 32, 96), 6.0)
    assert float(photometric_loss(m_left, m_right, six)) < 0.5 * float(photometric_loss(m_left, m_right, 0 * six))


def test_a_few_steps_lower_the_photometric_loss(bank):
    torch.manual_seed(0)
    model = build_model(small_config())
    batch = draw_batch(bank, 2, (32, 64), 0.0, torch.Generator().manual_seed(0))
    cfg = LossConfig(cost_volume=0.0, lr_consistency=0.0)

    def photo() -> float:
        with torch.no_grad():
            model.eval()
            d = model(batch["left"], batch["right"]).disparity
            model.train()
            return float(photometric_loss(batch["left"], batch["right"], d))

    before = photo()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(25):
        loss, _parts = compute_loss(model, batch, cfg, 0.5)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert photo() < 0.9 * before


def test_compute_loss_parts(bank):
    batch = draw_batch(bank, 2, (32, 64), 0.5, torch.Generator().manual_seed(1))
    total, parts = compute_loss(build_model(small_config()), batch, LossConfig(supervised=1.0), 0.1)
    assert set(parts) == {"photometric", "smoothness", "lr_consistency", "cost_volume", "supervised"}
    assert float(total.detach()) == pytest.approx(sum(parts.values()), rel=1e-5)
    _, late = compute_loss(build_model(small_config()), batch, LossConfig(), 0.9)
    assert "cost_volume" not in late  # decayed to 0 after half the budget


def test_checkpoint_round_trip_rebuilds_the_same_model(tmp_path):
    model = build_model(small_config()).eval()
    save_checkpoint(tmp_path / "a.pt", model, step=7)
    loaded, payload = load_model(tmp_path / "a.pt")
    assert payload["step"] == 7 and loaded.cfg == model.cfg
    x = torch.rand(1, 3, 32, 64)
    assert torch.equal(model(x, x).disparity, loaded(x, x).disparity)


def _truncated(good, path):
    path.write_bytes(good.read_bytes()[:500])


def _foreign(good, path):
    torch.save({"state_dict": torch.nn.Linear(2, 2).state_dict()}, path)


def _other_architecture(good, path):
    """The right format, but weights of a different architecture (a consistent file otherwise)."""
    payload = read_checkpoint(good)
    payload["state_dict"] = build_model().state_dict()
    payload[CHECKSUM_KEY] = tensor_checksum(payload)
    torch.save(payload, path)


@pytest.mark.parametrize("name, write, match", [
    ("truncated.pt", _truncated, "truncated.pt: not a readable checkpoint"),
    ("foreign.pt", _foreign, "foreign.pt: not a qseg-stereonet checkpoint"),
    ("other.pt", _other_architecture, "other.pt: weights do not match"),
    ("nope.pt", None, "no such checkpoint")])
def test_bad_checkpoints_are_clear_errors(tmp_path, name, write, match):
    good = tmp_path / "good.pt"
    save_checkpoint(good, build_model(small_config()))
    if write is not None:
        write(good, tmp_path / name)
    with pytest.raises(CheckpointError, match=match):
        load_model(tmp_path / name)


def test_train_writes_checkpoints_log_and_resumes(bank, tmp_path):
    out = tmp_path / "run"
    final = train(bank, out, _cfg(), small_config(), LossConfig(), {"test": 1}, show_progress=False, log=lambda s: None)
    payload = read_checkpoint(final)
    assert payload["step"] == 4 and payload["train_config"]["steps"] == 4 and payload["provenance"] == {"test": 1}
    load_model(final)  # rebuilds from the file alone
    rows = list(csv.DictReader(open(out / "loss.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4] and all(float(r["total"]) > 0 for r in rows)
    train(bank, out, _cfg(steps=6), small_config(), LossConfig(), {}, resume=True, show_progress=False,
          log=lambda s: None)
    assert read_checkpoint(out / "stereonet.pt")["step"] == 6
    assert len(list(csv.DictReader(open(out / "loss.csv")))) == 6


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(bank, tmp_path, monkeypatch):
    real = train_module.compute_loss
    calls = {"n": 0}

    def flaky(model, batch, cfg, progress):
        calls["n"] += 1
        total, parts = real(model, batch, cfg, progress)
        return (total * float("nan"), parts) if calls["n"] == 3 else (total, parts)

    monkeypatch.setattr(train_module, "compute_loss", flaky)
    out = tmp_path / "run"
    with pytest.raises(TrainingDiverged, match=r"at step 3 .*last.pt is kept"):
        train(bank, out, _cfg(), small_config(), LossConfig(), {}, show_progress=False, log=lambda s: None)
    assert read_checkpoint(out / "last.pt")["step"] == 2
    assert not (out / "stereonet.pt").exists()


def test_cli_train_eval_predict(tmp_path):
    runner = CliRunner()
    root = tmp_path / "synth"
    res = runner.invoke(main, ["synth", str(root), "--frames", "3", "--size", "160x64", "--seed", "0"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "run"
    res = runner.invoke(main, ["stereonet", "train", str(root), "--out", str(out), "--steps", "2",
                               "--batch-size", "1", "--crop", "64x32", "--split", "all", "--no-progress"])
    assert res.exit_code == 0, res.output
    model, payload = load_model(out / "stereonet.pt")
    assert payload["step"] == 2 and payload["provenance"]["frames"] == 3
    res = runner.invoke(main, ["stereonet", "eval", str(root), "--backend", "stereonet", "--checkpoint",
                               str(out / "stereonet.pt"), "--json", "--no-progress"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["stereonet", "predict", str(root), "--backend", "sgbm", "--out", str(tmp_path / "png"),
                               "--limit", "2"])
    assert res.exit_code == 0, res.output
    assert len(list((tmp_path / "png").glob("*.png"))) == 2
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    res = runner.invoke(main, ["stereonet", "eval", str(root), "--backend", "stereonet", "--checkpoint", str(bad)])
    assert res.exit_code == 1 and "bad.pt: not a readable checkpoint" in res.output
    res = runner.invoke(main, ["stereonet", "train", str(root), "--out", str(out), "--crop", "64"])
    assert res.exit_code == 2 and "WIDTHxHEIGHT" in res.output


def test_two_runs_of_the_same_command_give_bit_identical_weights(bank, tmp_path):
    torch.set_num_threads(1)  # the same thread count: the promise is per seed and thread count
    runs = [train(bank, tmp_path / f"run{i}", _cfg(steps=3), small_config(), LossConfig(), {},
                  show_progress=False, log=lambda s: None) for i in range(2)]
    a, b = (read_checkpoint(p)["state_dict"] for p in runs)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    budget = read_checkpoint(runs[0])["budget"]
    assert budget == {"steps": 3, "steps_done": 3, "minutes_cap": None, "stopped_early": False, "reason": "steps"}


def test_schedules_follow_the_step_not_the_clock(bank, tmp_path, monkeypatch):
    seen = []
    real = train_module.compute_loss

    def spy(model, batch, cfg, progress):
        seen.append(progress)
        return real(model, batch, cfg, progress)

    monkeypatch.setattr(train_module, "compute_loss", spy)
    train(bank, tmp_path / "run", _cfg(steps=4, minutes=60.0), small_config(), LossConfig(), {},
          show_progress=False, log=lambda s: None)
    assert seen == [0.0, 0.25, 0.5, 0.75]


def test_a_cap_that_stops_the_run_warns_and_is_recorded(bank, tmp_path, monkeypatch):
    clock = {"t": 0.0}

    def fake_monotonic() -> float:  # every call is one simulated minute: the cap ends after 2 steps
        clock["t"] += 20.0
        return clock["t"]

    monkeypatch.setattr(train_module.time, "monotonic", fake_monotonic)
    warnings = []
    final = train(bank, tmp_path / "run", _cfg(steps=50, minutes=1.0), small_config(), LossConfig(), {},
                  show_progress=False, log=lambda s: None, warn=warnings.append)
    budget = read_checkpoint(final)["budget"]
    assert budget["stopped_early"] is True and budget["reason"] == "minutes"
    assert budget["steps"] == 50 and 0 < budget["steps_done"] < 50 and budget["minutes_cap"] == 1.0
    assert len(warnings) == 1 and "stopped training after" in warnings[0]


def test_init_starts_from_a_checkpoint_and_refuses_bad_ones(bank, tmp_path):
    src = tmp_path / "src.pt"
    model = build_model(small_config())
    save_checkpoint(src, model)
    final = train(bank, tmp_path / "run", _cfg(steps=1, lr=1e-12), small_config(), LossConfig(), {},
                  show_progress=False, log=lambda s: None, init=src)
    payload = read_checkpoint(final)
    assert payload["init"] == str(src)
    key = "tower.net.0.weight"
    assert torch.allclose(payload["state_dict"][key], model.state_dict()[key], atol=1e-6)
    other = dataclasses.replace(small_config(), max_disparity=2 * small_config().max_disparity)
    with pytest.raises(CheckpointError, match=r"src.pt: checkpoint has max_disparity=\d+, this run asks for"):
        train(bank, tmp_path / "run2", _cfg(steps=1), other, LossConfig(), {}, show_progress=False,
              log=lambda s: None, init=src)


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("init") / "synth"
    assert CliRunner().invoke(main, ["synth", str(root), "--frames", "2", "--size", "160x64"]).exit_code == 0
    return root


@pytest.mark.parametrize("name, write, message", [
    ("missing.pt", None, "missing.pt: no such checkpoint"),
    ("corrupt.pt", lambda path: path.write_bytes(b"junk"), "corrupt.pt: not a readable checkpoint"),
    ("wrong.pt", lambda path: torch.save({"format": "qseg-segnet", "state_dict": {}}, path),
     "wrong.pt: not a qseg-stereonet checkpoint"),
    ("good.pt", lambda path: save_checkpoint(path, build_model(small_config())),
     "good.pt: checkpoint has max_disparity=")])
def test_cli_init_errors_are_one_line(synth_root, tmp_path, name, write, message):
    if write is not None:
        write(tmp_path / name)
    base = ["stereonet", "train", str(synth_root), "--out", str(tmp_path / "run"), "--steps", "1", "--split", "all",
            "--crop", "64x32", "--batch-size", "1", "--no-progress"]
    res = CliRunner().invoke(main, base + ["--init", str(tmp_path / name)])
    assert res.exit_code == 1 and message in res.output, res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1


def test_candidate_cross_entropy_alone_teaches_the_matcher():
    """The coarse candidates learn the right disparity from the cross-entropy term alone (with a bug in
    its units or sign the coarse estimate would not move to 8 px)."""
    torch.manual_seed(0)
    frame = make_frame(32, 96, seed=5, d_far=8, d_near=8, boxes=0)  # constant 8 px = candidate 1 at factor 8
    batch = draw_batch(FrameListSource([frame]), 1, (32, 96), 0.0, torch.Generator().manual_seed(0))
    model = build_model(small_config())
    cfg = LossConfig(photometric=0, smoothness=0, lr_consistency=0, cost_volume=0, supervised=1e-9, candidate_ce=1.0)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    def coarse() -> float:  # the coarse estimate away from the left border (no match there)
        with torch.no_grad():
            return float(model(batch["left"], batch["right"]).disparities[0][..., :, 2:].mean())

    before = coarse()
    for _ in range(40):
        loss, parts = compute_loss(model, batch, cfg, 0.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert abs(before - 8) > 2 and abs(coarse() - 8) < 1.0


def test_cli_supervision_modes_pick_their_objective(tmp_path):
    from pipeline.commands.stereonet import loss_config

    assert loss_config("none") == LossConfig()
    gt, sgbm = loss_config("gt"), loss_config("sgbm")
    assert gt.supervised > 0 and gt.candidate_ce > 0 and gt.cost_volume == 0 and gt.proxy == 0
    assert sgbm.proxy > 0 and sgbm.candidate_ce > 0 and sgbm.supervised == 0 and sgbm.lr_consistency == 0
    root = tmp_path / "synth"
    assert CliRunner().invoke(main, ["synth", str(root), "--frames", "2", "--size", "160x64"]).exit_code == 0
    res = CliRunner().invoke(main, ["stereonet", "train", str(root), "--out", str(tmp_path / "run"), "--steps", "2",
                                    "--split", "all", "--crop", "64x32", "--batch-size", "1", "--supervision", "sgbm",
                                    "--no-progress"])
    assert res.exit_code == 0, res.output
    payload = read_checkpoint(tmp_path / "run" / "stereonet.pt")
    assert payload["loss_config"]["proxy"] == 1.0 and "proxy_sgbm_config" in payload["provenance"]
