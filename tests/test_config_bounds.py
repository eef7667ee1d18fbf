"""Issue 21 item 7: every size-like config field is bounded by a module-level limit, refused in
one line naming the field (`--set uncertainty.edge_radius=100000` allocated 37 GiB in edge_spread)."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from labels.config import LabelConfig
from labels.errors import LabelConfigError
from pipeline.cli import main
from pipeline.labelling.run import LabellingError, LabelRunConfig
from stereonet.errors import BackendError
from stereonet.uncertainty import UncertaintyConfig
from tests._faults_helpers import one_line_error
from train.config import ModelConfig
from train.errors import TrainConfigError
from train.fit_config import DataConfig, RunConfig


@pytest.mark.parametrize("build, error, fragment", [
    (lambda: UncertaintyConfig(edge_radius=100000), BackendError, "edge_radius must be an integer within 0..64"),
    (lambda: UncertaintyConfig(bands=10**6, min_trusted=10**7), BackendError, "bands must be within 2..1000"),
    (lambda: LabelConfig(fit_iterations=10**6), LabelConfigError, "fit_sample * fit_iterations"),
    (lambda: LabelConfig(fit_points=10**9), LabelConfigError, "fit_points must be within 1..67108864"),
    (lambda: LabelRunConfig(frames_per_shard=10**7), LabellingError, "frames_per_shard must be at most 65536"),
    (lambda: LabelRunConfig(workers=10**5), LabellingError, "workers must be at most 256"),
    (lambda: DataConfig(batch_size=10**6), TrainConfigError, "data.batch_size"),
    (lambda: DataConfig(num_workers=10**4), TrainConfigError, "data.num_workers"),
    (lambda: RunConfig(threads=10**5), TrainConfigError, "run.threads"),
    (lambda: ModelConfig(decoder_channels=(10**6, 8, 8, 8, 8, 8)), TrainConfigError, "1..8192"),
    (lambda: ModelConfig(stem_channels=10**6), TrainConfigError, "model.stem_channels"),
    (lambda: ModelConfig(blocks_per_level=10**4), TrainConfigError, "model.blocks_per_level"),
], ids=["edge_radius", "bands", "fit_work", "fit_points", "frames_per_shard", "workers", "batch_size",
        "num_workers", "threads", "decoder_channels", "stem_channels", "blocks_per_level"])
def test_size_like_fields_are_bounded(build, error, fragment):
    with pytest.raises(error, match=fragment.replace("*", r"\*")):
        build()


def test_the_defaults_are_within_the_bounds():
    UncertaintyConfig(), LabelConfig(), LabelRunConfig(), DataConfig(), RunConfig(), ModelConfig()
    UncertaintyConfig(edge_radius=64)


def test_labels_fused_edge_radius_100000_is_one_line(tmp_path):
    checkpoint = tmp_path / "sn.pt"
    checkpoint.write_bytes(b"never read: the config is refused first")
    result = CliRunner().invoke(main, ["labels", str(tmp_path), "--out", str(tmp_path / "out"), "--depth", "fused",
                                       "--checkpoint", str(checkpoint), "--set", "uncertainty.edge_radius=100000",
                                       "--no-progress"])
    one_line_error(result, "edge_radius", "0..64")  # main: a traceback from a 37 GiB allocation
