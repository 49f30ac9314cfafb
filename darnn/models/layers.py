"""Small building blocks: fixed bilinear upsampling and padding to a multiple of the network stride."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def bilinear_kernel(factor: int) -> torch.Tensor:
    """(2f, 2f) bilinear interpolation kernel for upsampling by ``factor`` with a transposed convolution."""
    size = 2 * factor
    centre = factor - 0.5
    r = torch.arange(size, dtype=torch.float64)
    k1 = 1 - (r - centre).abs() / factor
    return (k1[:, None] * k1[None, :]).float()


class BilinearUp(nn.Module):
    """Per-channel transposed convolution with a bilinear kernel: (B, C, H, W) -> (B, C, fH, fW).

    ``learned=False`` (the paper's fixed deconvolutions) keeps the kernel as a buffer; ``learned=True``
    (FCN-8s) starts from it as a full C x C parameter.
    """

    def __init__(self, channels: int, factor: int, learned: bool = False):
        super().__init__()
        self.factor, self.channels, self.learned = factor, channels, learned
        kernel = bilinear_kernel(factor)
        if learned:
            weight = torch.zeros(channels, channels, 2 * factor, 2 * factor)
            weight[range(channels), range(channels)] = kernel
            self.weight = nn.Parameter(weight)
        else:
            self.register_buffer("weight", kernel.expand(channels, 1, -1, -1).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        groups = 1 if self.learned else self.channels
        return F.conv_transpose2d(x, self.weight, stride=self.factor, padding=self.factor // 2, groups=groups)


def pad_to_multiple(x: torch.Tensor, multiple: int) -> tuple[torch.Tensor, tuple[int, int]]:
    """Zero-pad (B, C, H, W) at the bottom and right to multiples of ``multiple``; returns (padded, (H, W))."""
    h, w = x.shape[-2:]
    ph, pw = (-h) % multiple, (-w) % multiple
    return (F.pad(x, (0, pw, 0, ph)) if ph or pw else x), (h, w)
