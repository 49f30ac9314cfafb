"""Recurrent units applied per pixel on (B, d, H, W) feature maps.

The states passed in are the *carried* states: the previous frame's states moved
to the current frame by data association (``darnn.association``), zeros where
nothing was associated (and on the first frame).
"""
from __future__ import annotations

import torch
from torch import nn


class DARU(nn.Module):
    """Data Associated Recurrent Unit (Xiang & Fox 2017, eqs. 2-5), one unit per pixel:

        w_hat = sigmoid(W [h~, x] + b)            (W: d x 2d, as a 1x1 conv; W = 0, b = 0 at start)
        w     = w~ + w_hat
        h     = ReLU((w~ / w) * h~ + (w_hat / w) * x)
        o     = h

    forward(x, h~, w~): each (B, d, H, W) -> (h, w). w >= w_hat > 0, so the division is safe where
    w~ = 0; ``eps`` guards the case of a sigmoid that underflows to 0.
    """

    def __init__(self, dim: int = 64, eps: float = 1e-6):
        super().__init__()
        self.gate = nn.Conv2d(2 * dim, dim, 1)
        nn.init.zeros_(self.gate.weight)
        nn.init.zeros_(self.gate.bias)
        self.dim, self.eps = dim, eps

    def forward(self, x: torch.Tensor, h: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        w_hat = torch.sigmoid(self.gate(torch.cat([h, x], dim=1)))
        w_new = w + w_hat
        h_new = torch.relu((w * h + w_hat * x) / w_new.clamp_min(self.eps))
        return h_new, w_new


class ConvGRU(nn.Module):
    """Convolutional GRU (the paper's Table 1 baseline): k x k convolutions over [h~, x].

        z = sigmoid(Wz [h~, x]),  r = sigmoid(Wr [h~, x]),  n = tanh(Wn [r * h~, x]),  h = (1 - z) h~ + z n

    forward(x, h~, w~) -> (h, w~): the weight state is passed through untouched, so both cells share
    one interface and one data association.
    """

    def __init__(self, dim: int = 64, kernel: int = 3):
        super().__init__()
        self.gates = nn.Conv2d(2 * dim, 2 * dim, kernel, padding=kernel // 2)
        self.candidate = nn.Conv2d(2 * dim, dim, kernel, padding=kernel // 2)
        self.dim = dim

    def forward(self, x: torch.Tensor, h: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z, r = torch.sigmoid(self.gates(torch.cat([h, x], dim=1))).chunk(2, dim=1)
        n = torch.tanh(self.candidate(torch.cat([r * h, x], dim=1)))
        return (1 - z) * h + z * n, w
