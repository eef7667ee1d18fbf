"""Issue 31 (smaller items): the shipped stereo network is checked against the sha256 the package
records before it is used; a replaced file, or a git-lfs pointer in its place, is one line that
says what to do."""

from __future__ import annotations

import hashlib
import shutil

import pytest
import torch
from click.testing import CliRunner

import pipeline.depth.shipped as shipped
from pipeline.cli import main
from pipeline.depth.backends import BackendError, make_backend
from pipeline.depth.checkpoint import save_checkpoint
from stereonet.model import build_model
from tests._faults_helpers import one_line_error
from tests._stereonet_helpers import small_config

LFS_POINTER = ("version https://git-lfs.github.com/spec/v1\n"
               "oid sha256:4d7a214614ab2935c943f9e0ff69d22eadbb8f32b1258daaa5e2ca24d17e2393\nsize 973019\n")


def test_the_recorded_sha256_is_the_shipped_files():
    assert shipped.recorded_sha256() == hashlib.sha256(shipped.SHIPPED_STEREONET.read_bytes()).hexdigest()
    assert shipped.default_checkpoint(None) == shipped.SHIPPED_STEREONET


@pytest.fixture
def replaced(tmp_path, monkeypatch):
    """SHIPPED_STEREONET pointed at a file of tmp_path (the recorded sha256 stays the package's)."""
    path = tmp_path / "weights" / "stereonet-kitti.pt"
    path.parent.mkdir()
    monkeypatch.setattr(shipped, "SHIPPED_STEREONET", path)
    return path


def test_another_valid_checkpoint_in_its_place_is_refused(replaced):
    torch.manual_seed(1)
    save_checkpoint(replaced, build_model(small_config()), step=1)  # loads fine: only the sha256 tells
    with pytest.raises(BackendError, match="stereonet-kitti.pt: sha256 .* is not the one this qseg ships"):
        make_backend("stereonet")
    with pytest.raises(BackendError, match="sha256"):
        make_backend("fused")
    make_backend("sgbm")  # no network, no check


def test_a_git_lfs_pointer_in_its_place_says_git_lfs_pull(replaced, tmp_path):
    replaced.write_text(LFS_POINTER)
    with pytest.raises(BackendError, match=r"stereonet-kitti.pt: is a git-lfs pointer, not the network: run `git lfs pull`"):
        make_backend("stereonet")
    root = tmp_path / "root"
    assert CliRunner().invoke(main, ["synth", str(root), "--frames", "1", "--size", "160x64"]).exit_code == 0
    result = CliRunner().invoke(main, ["labels", str(root), "--out", str(tmp_path / "out"), "--no-progress"])
    one_line_error(result, "git-lfs pointer", "git lfs pull")


def test_the_same_bytes_elsewhere_pass_and_an_explicit_checkpoint_is_not_checked(replaced, tmp_path):
    shutil.copyfile(shipped.SHIPPED_RECORD.with_suffix(".pt"), replaced)
    assert make_backend("stereonet").checkpoint == replaced
    own = tmp_path / "own.pt"
    save_checkpoint(own, build_model(small_config()), step=1)
    assert make_backend("stereonet", checkpoint=own).checkpoint == own
