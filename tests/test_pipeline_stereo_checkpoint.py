"""Issue 21 item 13: a stereonet checkpoint with a NaN weight (its checksum recomputed, so the file
itself is intact) is refused on load, naming the file and the tensor."""

from __future__ import annotations

import pytest
import torch
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.base.errors import StereoCheckpointError
from pipeline.depth.checkpoint import load_model, save_checkpoint
from pipeline.synth import SynthConfig, write_synth
from stereonet.model import build_model
from tests._faults_helpers import one_line_error
from tests._stereonet_helpers import small_config


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused_on_load(tmp_path, value):
    model = build_model(small_config())
    name, tensor = next((k, v) for k, v in model.state_dict().items() if v.is_floating_point() and v.numel() > 1)
    with torch.no_grad():
        tensor.view(-1)[1] = value
    path = tmp_path / "nan.pt"
    save_checkpoint(path, model, step=3)  # the checksum covers the NaN: the file reads back intact
    with pytest.raises(StereoCheckpointError, match=f"nan.pt: non-finite weights .* in {name.replace('.', '[.]')}"):
        load_model(path)


def test_labels_with_a_nan_checkpoint_is_one_line_naming_it(tmp_path):
    root = tmp_path / "k"
    write_synth(root, SynthConfig(frames=1, layout="stereo2015", width=64, height=32, seed=0), progress=False)
    model = build_model(small_config())
    with torch.no_grad():
        next(p for p in model.parameters() if p.numel() > 1).view(-1)[0] = float("nan")
    save_checkpoint(tmp_path / "nan.pt", model, step=3)
    result = CliRunner().invoke(main, ["labels", str(root), "--out", str(tmp_path / "out"), "--depth", "stereonet",
                                       "--checkpoint", str(tmp_path / "nan.pt"), "--no-progress"])
    # main: the run went on and every frame failed "the depth has no valid pixel in the crop"
    one_line_error(result, "nan.pt: non-finite weights")
