"""The paper's FCNs (single- and double-stream VGG16 layout) and the FCN-8s baseline of its Table 1.

Inputs are (B, 3 * streams, H, W): one 3-channel image per stream (RGB, depth or normals; RGB-D
is colour then depth). Any H, W: the input is padded to the network stride and the output cropped.
"""
from __future__ import annotations

import torch
from torch import nn

from .layers import BilinearUp, MatmulConv2d, pad_to_multiple
from .vgg import VGGFeatures, scaled


class Encoder(nn.Module):
    """One VGG16 feature stack per stream; conv4_3 and conv5_3 of the streams concatenated (late fusion)."""

    def __init__(self, streams: int = 1, width: float = 1.0):
        super().__init__()
        self.streams = nn.ModuleList(VGGFeatures(3, width) for _ in range(streams))
        self.channels = streams * scaled(512, width)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (B, 3 * streams, H, W), H and W multiples of 16 -> conv4_3 (B, C, H/8, W/8), conv5_3 (B, C, H/16, W/16)."""
        feats = [s(part) for s, part in zip(self.streams, x.split(3, dim=1))]
        return torch.cat([f["conv4_3"] for f in feats], 1), torch.cat([f["conv5_3"] for f in feats], 1)


class Embedding(nn.Module):
    """1x1 conv5_3 -> d (ReLU), fixed x2 bilinear up, plus 1x1 conv4_3 -> d (ReLU), fixed x8 up: (B, d, H, W)."""

    def __init__(self, in_channels: int, dim: int = 64):
        super().__init__()
        self.embed5 = nn.Sequential(nn.Conv2d(in_channels, dim, 1), nn.ReLU(inplace=True))
        self.embed4 = nn.Sequential(nn.Conv2d(in_channels, dim, 1), nn.ReLU(inplace=True))
        self.up2 = BilinearUp(dim, 2)
        self.up8 = BilinearUp(dim, 8)
        self.dim = dim

    def forward(self, conv4: torch.Tensor, conv5: torch.Tensor) -> torch.Tensor:
        # The x8 deconvolution of a channels-last input (a copy at 1/64 of the output's size) is several
        # times faster on the CPU than of a contiguous one, and yields a channels-last embedding, the
        # layout the DA-RNN's per-pixel states use.
        s = self.up2(self.embed5(conv5)) + self.embed4(conv4)
        return self.up8(s.contiguous(memory_format=torch.channels_last))


class FCN(nn.Module):
    """Single frame labelling: Encoder -> Embedding -> 1x1 classifier. forward: (B, 3s, H, W) -> (B, n, H, W) logits."""

    stride = 16

    def __init__(self, num_classes: int, streams: int = 1, width: float = 1.0, dim: int = 64):
        super().__init__()
        self.encoder = Encoder(streams, width)
        self.embedding = Embedding(self.encoder.channels, dim)
        self.classifier = nn.Conv2d(dim, num_classes, 1)

    def embed(self, x: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int]]:
        """The full-resolution embedding of the padded input (B, d, H', W') and the original size."""
        x, size = pad_to_multiple(x, self.stride)
        return self.embedding(*self.encoder(x)), size

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e, (h, w) = self.embed(x)
        return self.classifier(e)[..., :h, :w]


class FCN8s(nn.Module):
    """FCN-8s (Long et al.): VGG16 with 5 pools, fc6/fc7 as convolutions, skips from pool4 and pool3,
    learned x2 upsamplings initialised bilinear and a fixed x8 one. Single stream.
    forward: (B, 3, H, W) -> (B, n, H, W) logits.
    """

    stride = 32
    fc_float32 = True  # fc6, fc7, score_fr outside the CPU's autocast (forward); False: as the rest

    def __init__(self, num_classes: int, width: float = 1.0, fc_width: int = 4096, dropout: float = 0.5):
        super().__init__()
        self.features = VGGFeatures(3, width, pool5=True)
        fc = scaled(fc_width, width)
        self.fc = nn.Sequential(
            MatmulConv2d(self.features.out_channels, fc, 7, padding=3), nn.ReLU(inplace=True), nn.Dropout2d(dropout),
            nn.Conv2d(fc, fc, 1), nn.ReLU(inplace=True), nn.Dropout2d(dropout))
        self.score_fr = nn.Conv2d(fc, num_classes, 1)
        self.score_pool4 = nn.Conv2d(scaled(512, width), num_classes, 1)
        self.score_pool3 = nn.Conv2d(scaled(256, width), num_classes, 1)
        self.up2a = BilinearUp(num_classes, 2, learned=True)
        self.up2b = BilinearUp(num_classes, 2, learned=True)
        self.up8 = BilinearUp(num_classes, 8)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x, (h, w) = pad_to_multiple(x, self.stride)
        f = self.features(x)
        # fc6, fc7 and score_fr hold 119M of the 134M weights and see pool5's few positions: under the CPU's
        # bf16 autocast, casting them to bf16 every step and their gradients back cost more than their bf16
        # products save, so they run in float32 there (CUDA's autocast, where the casts are cheap, is kept).
        if self.fc_float32:
            with torch.autocast("cpu", enabled=False):
                fc = self.score_fr(self.fc(f["pool5"].float()))
        else:
            fc = self.score_fr(self.fc(f["pool5"]))
        s = self.up2a(fc) + self.score_pool4(f["pool4"])
        s = self.up2b(s) + self.score_pool3(f["pool3"])
        return self.up8(s)[..., :h, :w]
