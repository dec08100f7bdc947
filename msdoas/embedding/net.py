"""The VGG11-based embedding net (paper Table 1), its cost and its model files.

Architecture (input 128x64 RGB): conv3x3 64, pool, conv 128, pool, conv 256 x2, pool,
conv 512 x2, pool, conv 512 x2, pool, FC-6 4096, FC-7 4096, FC-8 1000 (no softmax), ReLU
after every hidden layer. ``width`` scales the conv channels and ``fc`` the FC-6/7 size so
the embedded default trains on two CPU cores; ``width=1, fc=4096`` is the paper's net.
``batch_norm`` adds BatchNorm after each conv (VGG11-BN), which trains from scratch far more
reliably than the plain VGG11 on a small dataset.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from msdoas.config import StageSettings
from msdoas.features import FEATURE_DIM
from msdoas.modelio import load_module, save_checkpoint

VGG11_PLAN: tuple[int | str, ...] = (64, "M", 128, "M", 256, 256, "M", 512, 512, "M", 512, 512,
                                     "M")
MODEL_FORMAT = "msdoas-embedding/1"


@dataclass(frozen=True)
class EmbeddingArch:
    width: float = 1.0
    fc: int = 4096
    batch_norm: bool = False

    def conv_channels(self) -> list[int]:
        return [max(4, int(round(c * self.width))) for c in VGG11_PLAN if c != "M"]


@dataclass(frozen=True)
class _NetSettings(StageSettings):
    """The net's shape, which both training and feature extraction read."""

    width: float = 0.125
    fc: int = 256
    batch_norm: bool = True

    @property
    def arch(self) -> EmbeddingArch:
        return EmbeddingArch(width=self.width, fc=self.fc, batch_norm=self.batch_norm)


class VGG11Embedding(nn.Module):
    """uint8 (N, 3, 128, 64) or float images -> (N, 1000) features."""

    def __init__(self, arch: EmbeddingArch) -> None:
        super().__init__()
        self.arch = arch
        layers: list[nn.Module] = []
        channels = 3
        widths = iter(arch.conv_channels())
        for item in VGG11_PLAN:
            if item == "M":
                layers.append(nn.MaxPool2d(2, 2))
                continue
            out = next(widths)
            layers.append(nn.Conv2d(channels, out, 3, padding=1, bias=not arch.batch_norm))
            if arch.batch_norm:
                layers.append(nn.BatchNorm2d(out))
            layers.append(nn.ReLU(inplace=True))
            channels = out
        self.features = nn.Sequential(*layers)
        self.fc6 = nn.Linear(channels * 4 * 2, arch.fc)
        self.fc7 = nn.Linear(arch.fc, arch.fc)
        self.fc8 = nn.Linear(arch.fc, FEATURE_DIM)
        self.relu = nn.ReLU(inplace=True)
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.Linear):
                nn.init.kaiming_uniform_(module.weight, nonlinearity="relu")
                nn.init.zeros_(module.bias)
        # Small output weights: initial distances sit where tanh(d/2) is not saturated.
        nn.init.normal_(self.fc8.weight, std=0.3 / math.sqrt(arch.fc))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(self.normalise(images)))

    @staticmethod
    def normalise(images: torch.Tensor) -> torch.Tensor:
        """uint8 (or [0, 1] float) images -> the net's input, (x / 255 - 0.45) * 4.

        In place on the one new tensor: each out-of-place step of a 256-crop batch is a
        25 MB allocation and pass (11 -> 4.5 ms a batch), same values.
        """
        if images.dtype == torch.uint8:
            x = images.float()
            x.mul_(1.0 / 255.0)
            x.sub_(0.45)
        else:
            x = images - 0.45
        return x.mul_(4.0)

    def head(self, conv_output: torch.Tensor) -> torch.Tensor:
        """FC-6..FC-8 of the flattened conv output.

        Under bf16 autocast this head (~1-6% of the FLOPs) stays in fp32: it cuts the bf16
        feature error by a third.
        """
        with torch.autocast(conv_output.device.type, enabled=False):
            return self.fc_layers(conv_output.flatten(1).float())

    def fc_layers(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc8(self.relu(self.fc7(self.relu(self.fc6(x)))))


def layer_shapes(model: VGG11Embedding) -> list[tuple[str, tuple[int, ...]]]:
    """(layer, output shape C x H x W or features) for one 128x64 input, as in Table 1."""
    shapes = []
    x = torch.zeros(1, 3, 128, 64)
    conv, pool = 0, 0
    block_of = [1, 2, 3, 3, 4, 4, 5, 5]
    within = [1, 1, 1, 2, 1, 2, 1, 2]
    with torch.no_grad():
        for module in model.features:
            x = module(x)
            if isinstance(module, nn.Conv2d):
                shapes.append((f"Conv-{block_of[conv]}-{within[conv]}", tuple(x.shape[1:])))
                conv += 1
            elif isinstance(module, nn.MaxPool2d):
                pool += 1
                shapes.append((f"Pool-{pool}", tuple(x.shape[1:])))
        x = x.flatten(1)
        for name in ("fc6", "fc7", "fc8"):
            x = getattr(model, name)(x)
            shapes.append((f"FC-{name[2]}", tuple(x.shape[1:])))
    return shapes


def flops_per_crop(arch: EmbeddingArch) -> float:
    """Multiply-adds x 2 of one forward pass (convolutions and FC layers)."""
    total, h, w, c = 0.0, 128, 64, 3
    widths = iter(arch.conv_channels())
    for item in VGG11_PLAN:
        if item == "M":
            h, w = h // 2, w // 2
        else:
            out = next(widths)
            total += 2.0 * h * w * out * c * 9
            c = out
    total += 2.0 * (c * 8 * arch.fc + arch.fc * arch.fc + arch.fc * FEATURE_DIM)
    return total


def _to_tensor(pixels: np.ndarray, device: torch.device) -> torch.Tensor:
    """(n, 128, 64, 3) uint8 -> (n, 3, 128, 64) uint8 in channels_last memory."""
    tensor = torch.from_numpy(np.ascontiguousarray(pixels)).to(device)
    return tensor.permute(0, 3, 1, 2)


def save_model(path: str | Path, model: VGG11Embedding) -> None:
    save_checkpoint(path, MODEL_FORMAT, asdict(model.arch), model)


def load_model(path: str | Path, device: torch.device,
               expected: EmbeddingArch | None = None) -> VGG11Embedding:
    """Load with ``weights_only=True`` (a model file is data, never code)."""
    model = load_module(path, MODEL_FORMAT, EmbeddingArch, VGG11Embedding, expected,
                        "snakemake results/embedding/model.pt")
    return model.to(device).to(memory_format=torch.channels_last).eval()
