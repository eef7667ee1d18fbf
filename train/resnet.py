"""ResNet-18 / ResNet-50 encoders with torchvision's parameter names (no classifier head).

The layout follows torchvision's `resnet.py` (v1.5: the stride of a bottleneck sits on its 3x3
conv), so a torchvision state-dict file the user has locally loads with `load_encoder_weights`.
Nothing is downloaded.  The forward returns the feature maps at strides 4, 8, 16 and 32.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor, nn

from pipeline.base.io_utils import first_sentence
from train.errors import TrainError

__all__ = ["ResNet", "resnet18", "resnet50", "load_encoder_weights", "EncoderWeightsError", "SKIP_CHANNELS",
           "IMAGENET_MEAN", "IMAGENET_STD"]

# The RGB normalisation (on [0, 1] images) the ImageNet-trained encoder weights expect; every network
# built on these encoders (train.model, train.dense_lite) normalises its input with it.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# Channels of the maps at strides 4, 8, 16, 32.
SKIP_CHANNELS = {"resnet18": (64, 128, 256, 512), "resnet50": (256, 512, 1024, 2048)}
# torchvision's classifier; present in its files, not used by a segmentation encoder.
CLASSIFIER_KEYS = ("fc.weight", "fc.bias")


class EncoderWeightsError(TrainError, ValueError):
    """An encoder weights file that does not match the architecture; the message names file and key."""


def _conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)


def _conv1x1(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, width: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1, self.bn1 = _conv3x3(cin, width, stride), nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.conv2, self.bn2 = _conv3x3(width, width), nn.BatchNorm2d(width)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, width: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1, self.bn1 = _conv1x1(cin, width), nn.BatchNorm2d(width)
        self.conv2, self.bn2 = _conv3x3(width, width, stride), nn.BatchNorm2d(width)
        self.conv3, self.bn3 = _conv1x1(width, width * 4), nn.BatchNorm2d(width * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """torchvision's ResNet without avgpool/fc.  forward(x (B, 3, H, W)) -> {stride: (B, C, H/s, W/s)}
    for strides 4, 8, 16, 32; x is expected ImageNet-normalised."""

    def __init__(self, block: type[nn.Module], layers: tuple[int, int, int, int]):
        super().__init__()
        self.inplanes = 64
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self.layer1 = self._make_layer(block, 64, layers[0], 1)
        self.layer2 = self._make_layer(block, 128, layers[1], 2)
        self.layer3 = self._make_layer(block, 256, layers[2], 2)
        self.layer4 = self._make_layer(block, 512, layers[3], 2)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def _make_layer(self, block: type[nn.Module], width: int, blocks: int, stride: int) -> nn.Sequential:
        downsample = None
        if stride != 1 or self.inplanes != width * block.expansion:
            downsample = nn.Sequential(_conv1x1(self.inplanes, width * block.expansion, stride),
                                       nn.BatchNorm2d(width * block.expansion))
        layers = [block(self.inplanes, width, stride, downsample)]
        self.inplanes = width * block.expansion
        layers += [block(self.inplanes, width) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x: Tensor) -> dict[int, Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        c4 = self.layer1(x)
        c8 = self.layer2(c4)
        c16 = self.layer3(c8)
        return {4: c4, 8: c8, 16: c16, 32: self.layer4(c16)}


def resnet18() -> ResNet:
    return ResNet(BasicBlock, (2, 2, 2, 2))


def resnet50() -> ResNet:
    return ResNet(Bottleneck, (3, 4, 6, 3))


ENCODER_BUILDERS = {"resnet18": resnet18, "resnet50": resnet50}


def load_encoder_weights(model: nn.Module, path: str | os.PathLike) -> list[str]:
    """Load a local torchvision ResNet state-dict file into `model` (a ResNet, or a network with an
    `.encoder` ResNet).  Strict: every encoder key must be present with its shape, and nothing but
    torchvision's classifier (fc.*) may be left over; otherwise EncoderWeightsError names the file and
    the keys.  Also accepts a checkpoint dict holding the weights under "state_dict".
    Returns the ignored keys (the classifier's).
    """
    path = Path(path)
    encoder = getattr(model, "encoder", model)
    if not isinstance(encoder, ResNet):
        raise TypeError(f"load_encoder_weights: expected a ResNet or a model with .encoder, got {type(model).__name__}")
    if not path.is_file():
        raise EncoderWeightsError(f"{path}: encoder weights file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt files; report them as one
        raise EncoderWeightsError(f"{path}: not a readable torch state-dict file ({first_sentence(exc)})") from None
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise EncoderWeightsError(f"{path}: expected a state dict, got {type(state).__name__}")
    expected = encoder.state_dict()
    ignored = [k for k in CLASSIFIER_KEYS if k in state]
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected) - set(ignored))
    if missing or unexpected:
        raise EncoderWeightsError(f"{path}: not a torchvision {_arch_name(encoder)} state dict: "
                                  f"missing {missing[:5]}{'...' if len(missing) > 5 else ''} "
                                  f"({len(missing)}), unexpected {unexpected[:5]}"
                                  f"{'...' if len(unexpected) > 5 else ''} ({len(unexpected)})")
    for key, ref in expected.items():
        if tuple(state[key].shape) != tuple(ref.shape):
            raise EncoderWeightsError(f"{path}: {key} has shape {tuple(state[key].shape)}, "
                                      f"expected {tuple(ref.shape)} for {_arch_name(encoder)}")
    encoder.load_state_dict({k: state[k] for k in expected}, strict=True)
    return ignored


def _arch_name(encoder: ResNet) -> str:
    return "resnet50" if isinstance(encoder.layer1[0], Bottleneck) else "resnet18"
