"""Small building blocks: fixed bilinear upsampling, padding to a multiple of the network stride, a large-kernel
convolution computed as a matrix product."""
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


LOW_PRECISION = (torch.bfloat16, torch.float16)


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
        if self.learned:
            return F.conv_transpose2d(x, self.weight, stride=self.factor, padding=self.factor // 2)
        # The fixed kernel always in float32, outside autocast: oneDNN's bf16 grouped strided deconvolution
        # was about 10x slower than its float32 one on the CPU (a tenth of a bf16 DA-RNN training step), and
        # float32 keeps the interpolation exact to float32 rounding. A float32 input takes the same op as before.
        with torch.autocast(x.device.type, enabled=False):
            return F.conv_transpose2d(x.float() if x.dtype in LOW_PRECISION else x, self.weight,
                                      stride=self.factor, padding=self.factor // 2, groups=self.channels)


def pad_to_multiple(x: torch.Tensor, multiple: int) -> tuple[torch.Tensor, tuple[int, int]]:
    """Zero-pad (B, C, H, W) at the bottom and right to multiples of ``multiple``; returns (padded, (H, W))."""
    h, w = x.shape[-2:]
    ph, pw = (-h) % multiple, (-w) % multiple
    return (F.pad(x, (0, pw, 0, ph)) if ph or pw else x), (h, w)


class MatmulConv2d(nn.Conv2d):
    """``nn.Conv2d`` (same parameters, same state dict) computed as unfold + one matrix product.

    For FCN-8s's fc6, a 7x7 convolution from 512 to 4096 channels over pool5's few positions: oneDNN's
    CPU backward for that shape took 13 s a step on a 2-core EPYC, the matrix product 0.5 s (the sums
    are the same; the float rounding differs by ~1e-6). Stride 1, no dilation or groups.
    forward: (B, C, H, W) -> (B, out_channels, H + 2p - k + 1, W + 2p - k + 1).
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if (self.stride != (1, 1) or self.dilation != (1, 1) or self.groups != 1 or self.padding_mode != "zeros"
                or isinstance(self.padding, str)):  # forward's output size needs numeric padding
            raise ValueError("MatmulConv2d supports stride 1, dilation 1, groups 1 and numeric zero padding only")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        (kh, kw), (ph, pw) = self.kernel_size, self.padding
        cols = F.unfold(x, self.kernel_size, padding=self.padding)  # (B, C*kh*kw, L)
        y = torch.matmul(self.weight.view(self.out_channels, -1), cols)  # (B, out, L)
        if self.bias is not None:
            y = y + self.bias[:, None]
        return y.view(b, self.out_channels, h + 2 * ph - kh + 1, w + 2 * pw - kw + 1)
