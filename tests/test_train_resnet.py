"""The encoders carry torchvision's exact parameter names, and torchvision files load strictly."""

import pytest
import torch

from train.config import ModelConfig
from train.model import build_model
from train.resnet import EncoderWeightsError, load_encoder_weights, resnet18, resnet50

# torchvision.models.resnet18().state_dict() keys, written out from the public architecture
# (conv1/bn1, layer1..4 of two BasicBlocks, downsample on the first block of layers 2-4, fc).
_BN = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
_R18_MODULES = """
conv1 bn1
layer1.0.conv1 layer1.0.bn1 layer1.0.conv2 layer1.0.bn2
layer1.1.conv1 layer1.1.bn1 layer1.1.conv2 layer1.1.bn2
layer2.0.conv1 layer2.0.bn1 layer2.0.conv2 layer2.0.bn2 layer2.0.downsample.0 layer2.0.downsample.1
layer2.1.conv1 layer2.1.bn1 layer2.1.conv2 layer2.1.bn2
layer3.0.conv1 layer3.0.bn1 layer3.0.conv2 layer3.0.bn2 layer3.0.downsample.0 layer3.0.downsample.1
layer3.1.conv1 layer3.1.bn1 layer3.1.conv2 layer3.1.bn2
layer4.0.conv1 layer4.0.bn1 layer4.0.conv2 layer4.0.bn2 layer4.0.downsample.0 layer4.0.downsample.1
layer4.1.conv1 layer4.1.bn1 layer4.1.conv2 layer4.1.bn2
""".split()


def torchvision_resnet18_keys():
    keys = []
    for m in _R18_MODULES:
        is_bn = ".bn" in m or m == "bn1" or m.endswith("downsample.1")
        keys += [f"{m}.{s}" for s in _BN] if is_bn else [f"{m}.weight"]
    return keys + ["fc.weight", "fc.bias"]


def test_resnet18_keys_match_torchvision():
    expected = torchvision_resnet18_keys()
    assert len(expected) == 122  # torchvision resnet18: 62 parameters + 60 BN buffers
    ours = list(resnet18().state_dict())
    assert ours + ["fc.weight", "fc.bias"] == expected
    # Parameter count of torchvision resnet18 (11,689,512) minus its fc (512 * 1000 + 1000).
    assert sum(p.numel() for p in resnet18().parameters()) == 11_689_512 - 513_000


def test_resnet50_structure_matches_torchvision():
    state = resnet50().state_dict()
    assert len(state) + 2 == 320  # torchvision resnet50 state dict: 161 parameters + 159 BN buffers
    assert sum(p.numel() for p in resnet50().parameters()) == 25_557_032 - 2_049_000
    shapes = {"conv1.weight": (64, 3, 7, 7), "layer1.0.downsample.0.weight": (256, 64, 1, 1),
              "layer2.0.conv2.weight": (128, 128, 3, 3), "layer3.5.bn3.running_var": (1024,),
              "layer4.2.conv3.weight": (2048, 512, 1, 1)}
    for key, shape in shapes.items():
        assert tuple(state[key].shape) == shape, key
    # v1.5: the stride of a bottleneck sits on its 3x3 conv.
    assert resnet50().layer2[0].conv2.stride == (2, 2) and resnet50().layer2[0].conv1.stride == (1, 1)


def test_feature_strides():
    feats = resnet18().eval()(torch.rand(1, 3, 64, 96))
    assert {s: tuple(f.shape) for s, f in feats.items()} == {
        4: (1, 64, 16, 24), 8: (1, 128, 8, 12), 16: (1, 256, 4, 6), 32: (1, 512, 2, 3)}


def test_load_encoder_weights_roundtrip(tmp_path):
    src = resnet18()
    state = dict(src.state_dict())
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    model = build_model(ModelConfig())
    assert load_encoder_weights(model, path) == ["fc.weight", "fc.bias"]
    torch.testing.assert_close(model.encoder.layer3[1].conv2.weight, src.layer3[1].conv2.weight)


def _r50(path):
    torch.save(resnet50().state_dict(), path)


def _bad_conv1(path):
    state = resnet18().state_dict()
    state["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(state, path)


@pytest.mark.parametrize("name, write, match", [
    ("nope.pth", None, "not found"),
    ("r50.pth", _r50, "r50.pth: not a torchvision resnet18"),
    ("bad.pth", _bad_conv1, r"conv1.weight has shape \(64, 3, 3, 3\)"),
    ("junk.pth", lambda path: path.write_bytes(b"not a torch file"), "not a readable")])
def test_load_encoder_weights_errors(tmp_path, name, write, match):
    if write is not None:
        write(tmp_path / name)
    with pytest.raises(EncoderWeightsError, match=match):
        load_encoder_weights(build_model(ModelConfig()), tmp_path / name)
