"""The quality gates: pure verdicts from numbers, the demo's gate step, and a `labels` run whose
stereo backend is a random-weights network (broken on purpose) warning loudly."""

from __future__ import annotations

import json

import pytest
import torch
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.report.demo_gates import GATES_FILE, demo_gate_results
from pipeline.report.demo_gates import main as gates_main
from pipeline.report.quality_gates import (
    QualityThresholds, budget_gate, depth_gate, failed, label_noise_gate, warning_block,
)
from pipeline.shards.store import read_index
from pipeline.depth.checkpoint import save_checkpoint
from pipeline.synth import SynthConfig, write_synth
from stereonet.model import build_model

from _stereonet_helpers import small_config

SGBM = {"d1_all": 0.141, "epe": 1.30, "frames": 20}  # the README's demo numbers


def test_depth_gate_passes_a_working_network_and_fails_a_broken_one():
    assert depth_gate({"d1_all": 0.081, "frames": 20}, SGBM).status == "pass"  # README demo run
    assert depth_gate({"d1_all": 0.0, "frames": 20}, SGBM, name="gt").status == "pass"  # --depth gt
    assert depth_gate({"d1_all": 0.19, "frames": 20}, SGBM).status == "pass"  # within SGBM + 5 points
    broken = depth_gate({"d1_all": 0.979, "frames": 20}, SGBM)  # issue 14's 35-step checkpoint
    assert broken.status == "fail" and "97.9 %" in broken.message and "14.1 %" in broken.message
    assert depth_gate({"d1_all": 0.2, "frames": 20}, SGBM).status == "fail"
    assert depth_gate({"d1_all": 0.2, "frames": 20}, SGBM, th=QualityThresholds(d1_margin=0.1)).status == "pass"
    # nothing to judge fails (issue 31: these were "skipped", so passed)
    assert depth_gate(None, SGBM).status == "fail" and not depth_gate(None, SGBM).passed
    assert depth_gate({"d1_all": float("nan"), "frames": 3}, SGBM).status == "fail"
    assert depth_gate({"d1_all": 0.5, "frames": 0}, SGBM).status == "fail"


def test_label_noise_gate():
    assert label_noise_gate(0.751).status == "pass"
    assert label_noise_gate(0.087).status == "fail"
    assert label_noise_gate(None).status == "fail"  # no comparison: nothing to judge


def test_budget_gate_reads_old_and_new_checkpoints():
    assert budget_gate(None).status == "skipped"
    done = {"steps": 300, "steps_done": 300, "minutes_cap": 8.0, "stopped_early": False, "reason": "steps"}
    assert budget_gate(done).status == "pass"
    early = budget_gate({**done, "steps_done": 35, "stopped_early": True, "reason": "minutes"})
    assert early.status == "fail" and early.severity == "warn" and "8-minute cap" in early.message
    assert "35 of 300" in early.message
    assert budget_gate({"stopped_early": True}).status == "fail"  # missing keys do not crash
    assert failed([early]) == [] and failed([early], "warn") == [early]


def test_warning_block_only_when_something_did_not_pass():
    good = [depth_gate({"d1_all": 0.08, "frames": 5}, SGBM), label_noise_gate(0.75), budget_gate(None)]
    assert warning_block(good) == []
    bad = warning_block([depth_gate({"d1_all": 0.9, "frames": 5}, SGBM), label_noise_gate(0.75)])
    assert bad[0].startswith("> **WARNING: the depth reference looks broken")
    assert sum(line.startswith("> - FAILED") for line in bad) == 1
    note = warning_block([budget_gate({"stopped_early": True, "steps": 9, "steps_done": 2})])
    assert "NOTE" in note[2] and "broken" not in note[0]


def _demo_dir(tmp_path, d1: float, miou: float, stopped_early: bool | None):
    (tmp_path / "stereonet-eval.json").write_text(json.dumps({"summary": {"d1_all": d1, "frames": 4}}))
    (tmp_path / "sgbm-eval.json").write_text(json.dumps({"summary": {"d1_all": 0.14, "frames": 4}}))
    (tmp_path / "label-noise.json").write_text(json.dumps({"miou": miou}))
    extra = {} if stopped_early is None else {"budget": {"steps": 50, "steps_done": 7, "minutes_cap": 1.0,
                                                         "stopped_early": stopped_early, "reason": "minutes"}}
    save_checkpoint(tmp_path / "stereonet" / "stereonet.pt", build_model(small_config()), step=7, **extra)
    return tmp_path


def test_demo_gate_step_fails_a_broken_run_and_accepts_it_with_warn(tmp_path, capsys):
    out = _demo_dir(tmp_path, d1=0.9, miou=0.1, stopped_early=True)
    results = demo_gate_results(out)
    assert [r.status for r in results] == ["fail", "fail", "fail"]
    assert gates_main([str(out)]) == 1 and not (out / GATES_FILE).exists()
    err = capsys.readouterr().err
    assert "2 quality gate(s) failed" in err and "NOTE quality gate stereonet training budget" in err
    assert gates_main([str(out), "--on-failure", "warn"]) == 0
    record = json.loads((out / GATES_FILE).read_text())
    assert record["passed"] is False and len(record["gates"]) == 3


def test_demo_gate_step_is_quiet_on_a_good_run_and_an_old_checkpoint(tmp_path, capsys):
    out = _demo_dir(tmp_path, d1=0.08, miou=0.75, stopped_early=None)
    assert [r.status for r in demo_gate_results(out)] == ["pass", "pass", "skipped"]
    assert gates_main([str(out)]) == 0 and json.loads((out / GATES_FILE).read_text())["passed"] is True
    assert capsys.readouterr().err == ""


@pytest.fixture(scope="module")
def gt_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("gates") / "kitti"
    write_synth(root, SynthConfig(frames=2, layout="stereo2015", width=256, height=96, seed=4), progress=False)
    return root


def test_labels_with_a_random_weights_network_warns_loudly(gt_root, tmp_path):
    torch.manual_seed(0)
    ckpt = tmp_path / "random.pt"
    save_checkpoint(ckpt, build_model(small_config()), step=0)
    # --min-confidence 0: the depth confidence filter would leave such frames out; here they must be
    # labelled and scored so that the gate can warn.
    res = CliRunner().invoke(main, ["labels", str(gt_root), "--out", str(tmp_path / "s"), "--depth", "stereonet",
                                    "--checkpoint", str(ckpt), "--no-progress", "--num-levels", "4",
                                    "--min-confidence", "0"])
    assert res.exit_code == 0, res.output  # the shards are intact; the warning is about their quality
    assert "WARNING: the depth reference looks broken" in res.stderr
    assert "FAILED depth: D1-all against SGBM" in res.stderr
    index = read_index(tmp_path / "s")
    scores = index["depth_scores"]
    assert scores["frames"] == 2 and scores["backend_name"] == "stereonet"
    assert scores["backend"]["d1_all"] > scores["sgbm"]["d1_all"] + 0.05
    assert [g["status"] for g in index["quality_gates"]] == ["fail"]


def test_labels_with_sgbm_records_its_scores_and_no_gate(gt_root, tmp_path):
    res = CliRunner().invoke(main, ["labels", str(gt_root), "--out", str(tmp_path / "s"), "--depth", "sgbm",
                                    "--no-progress", "--num-levels", "4", "--json", "--score-frames", "1"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["depth_scores"]["frames"] == 1 and "sgbm" not in data["depth_scores"]  # a sample: 1 per shard
    assert 0 <= data["depth_scores"]["backend"]["d1_all"] < 1 and data["quality_gates"] == []
    assert res.stderr == ""


# --- issue 21 item 9: a gate whose input is missing or unreadable fails ----------------------------

def test_demo_gates_on_a_missing_folder_fail_and_create_nothing(tmp_path, capsys):
    out = tmp_path / "nowhere"
    assert gates_main([str(out)]) == 1 and gates_main([str(out), "--on-failure", "warn"]) == 1
    assert not out.exists()  # main: exit 0, the folder made, "passed": true
    assert "no such demo folder" in capsys.readouterr().err


@pytest.mark.parametrize("broken, text", [
    ("stereonet-eval.json", "{bad"),
    ("sgbm-eval.json", None),
    ("label-noise.json", "[1, 2]"),
    ("stereonet-eval.json", '{"no_summary": 1}'),
])
def test_a_gate_whose_input_is_missing_or_unreadable_fails(tmp_path, capsys, broken, text):
    out = _demo_dir(tmp_path, d1=0.08, miou=0.75, stopped_early=False)
    if text is None:
        (out / broken).unlink()
    else:
        (out / broken).write_text(text)
    results = {r.name: r for r in demo_gate_results(out)}
    bad = [r for r in results.values() if r.status == "fail"]
    assert len(bad) == 1 and str(out / broken) in bad[0].message, results  # main: "skipped", so passed
    assert gates_main([str(out)]) == 1 and not (out / GATES_FILE).exists()
    assert f"FAILED quality gate {bad[0].name}" in capsys.readouterr().err


def test_a_missing_checkpoint_fails_the_budget_gate_as_a_note(tmp_path):
    out = _demo_dir(tmp_path, d1=0.08, miou=0.75, stopped_early=False)
    (out / "stereonet" / "stereonet.pt").unlink()
    budget = demo_gate_results(out)[2]
    assert (budget.severity, budget.status) == ("warn", "fail") and "stereonet.pt: missing" in budget.message


# --- issue 31 defect 8: a gate without a finite number fails, naming the file and the key ----------

@pytest.mark.parametrize("name, text, key", [
    ("label-noise.json", '{"miou": "NaN"}', "miou"),
    ("label-noise.json", "{}", "miou"),
    ("label-noise.json", '{"miou": NaN}', "miou"),
    ("label-noise.json", '{"miou": null}', "miou"),
    ("label-noise.json", '{"miou": true}', "miou"),
    ("label-noise.json", '{"miou": 75.1}', "miou"),  # a percentage where a fraction belongs
    ("stereonet-eval.json", '{"summary": {}}', "d1_all"),
    ("stereonet-eval.json", '{"summary": {"d1_all": NaN, "frames": 4}}', "d1_all"),
    ("stereonet-eval.json", '{"summary": {"d1_all": 0.08, "frames": 0}}', "frames"),
    ("sgbm-eval.json", '{"summary": {"d1_all": "0.14", "frames": 4}}', "d1_all"),
    ("sgbm-eval.json", '{"summary": {"d1_all": Infinity, "frames": 4}}', "d1_all"),
])
def test_a_gate_without_a_finite_number_fails_naming_file_and_key(tmp_path, capsys, name, text, key):
    out = _demo_dir(tmp_path, d1=0.08, miou=0.75, stopped_early=False)
    (out / name).write_text(text)
    bad = [r for r in demo_gate_results(out) if r.status == "fail"]
    assert len(bad) == 1, bad  # main: "skipped", so passed
    assert str(out / name) in bad[0].message and f'"{key}"' in bad[0].message, bad[0].message
    assert gates_main([str(out)]) == 1 and not (out / GATES_FILE).exists()
    err = capsys.readouterr().err
    assert f"FAILED quality gate {bad[0].name}" in err and str(out / name) in err
    assert gates_main([str(out), "--on-failure", "warn"]) == 0
    assert json.loads((out / GATES_FILE).read_text())["passed"] is False


def test_the_pure_gates_fail_without_a_finite_number():
    for value in (None, float("nan"), float("inf"), "0.7", True, 1.5, -0.1):
        result = label_noise_gate(value)
        assert (result.status, result.passed) == ("fail", False), value
        assert '"miou"' in result.message
    for backend in (None, {}, {"d1_all": float("nan"), "frames": 3}, {"d1_all": "0.1", "frames": 3},
                    {"d1_all": 0.5, "frames": 0}, {"d1_all": 0.5}):
        result = depth_gate(backend, SGBM)
        assert (result.status, result.passed) == ("fail", False), backend
    assert not depth_gate({"d1_all": 0.08, "frames": 20}, {"d1_all": float("nan"), "frames": 20}).passed
    assert '"d1_all"' in depth_gate({"d1_all": float("nan"), "frames": 3}, SGBM).message
