"""VGG16 feature stacks with a width multiplier, in torchvision's parameter naming.

``features.<i>.weight`` / ``.bias`` follow torchvision's ``vgg16().features`` indices; pretrained
weights come from local files through ``darnn.models.backbone`` (nothing is downloaded).
"""
from __future__ import annotations

import torch
from torch import nn

#: VGG16 convolution widths per block (conv1_1 .. conv5_3).
VGG16_BLOCKS = ((64, 64), (128, 128), (256, 256, 256), (512, 512, 512), (512, 512, 512))


def scaled(channels: int, width: float) -> int:
    return max(8, int(round(channels * width)))


class VGGFeatures(nn.Module):
    """conv1_1 .. conv5_3 (3x3, ReLU) with max pools after blocks 1-4, and, with ``pool5``, after block 5.

    forward(x: (B, C, H, W)) -> dict of feature maps: ``conv3_3`` (1/4), ``pool3`` and ``conv4_3`` (1/8),
    ``pool4`` and ``conv5_3`` (1/16) and, with pool5, ``pool5`` (1/32). H and W must be multiples of 16
    (32 with pool5).
    """

    def __init__(self, in_channels: int = 3, width: float = 1.0, pool5: bool = False):
        super().__init__()
        layers: list[nn.Module] = []
        self.taps: dict[int, str] = {}
        c = in_channels
        for b, block in enumerate(VGG16_BLOCKS):
            for out in block:
                layers += [nn.Conv2d(c, scaled(out, width), 3, padding=1), nn.ReLU(inplace=True)]
                c = scaled(out, width)
            if b in (2, 3, 4):
                self.taps[len(layers) - 1] = f"conv{b + 1}_3"
            if b < 4 or pool5:
                layers.append(nn.MaxPool2d(2, 2))
                if b >= 2:
                    self.taps[len(layers) - 1] = f"pool{b + 1}"
        self.features = nn.Sequential(*layers)
        self.out_channels = c

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        out = {}
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in self.taps:
                out[self.taps[i]] = x
        return out
