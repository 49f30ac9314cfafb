"""Recurrent units applied per pixel on (B, d, H, W) feature maps.

The states passed in are the *carried* states: the previous frame's states moved
to the current frame by data association (``darnn.association``), zeros where
nothing was associated (and on the first frame).
"""
from __future__ import annotations

import torch
from torch import nn

from .daru_update import DARUUpdate


class DARU(nn.Module):
    """Data Associated Recurrent Unit (Xiang & Fox 2017, eqs. 2-5), one unit per pixel:

        w_hat = sigmoid(W [h~, x] + b)            (W: d x 2d, as a 1x1 conv; W = 0, b = 0 at start)
        w     = w~ + w_hat
        h     = ReLU((w~ / w) * h~ + (w_hat / w) * x)
        o     = h

    forward(x, h~, w~): each (B, d, H, W), or h~ = w~ = None for zero states (the first frame, which
    then skips the h~ half of the gate) -> (h, w). w >= w_hat > 0, so the division is safe where
    w~ = 0; ``eps`` guards a sigmoid that underflows to 0. ``fused``: None runs the elementwise update as
    compiled kernels where available (``darnn.models.daru_update``), False as eager torch ops.
    """

    def __init__(self, dim: int = 64, eps: float = 1e-6):
        super().__init__()
        self.gate = nn.Conv2d(2 * dim, dim, 1)
        nn.init.zeros_(self.gate.weight)
        nn.init.zeros_(self.gate.bias)
        self.dim, self.eps = dim, eps
        self.fused: bool | None = None

    def forward(self, x: torch.Tensor, h: torch.Tensor | None, w: torch.Tensor | None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        d = x.shape[1]
        weight = self.gate.weight.view(d, 2 * d)
        # The 1x1 gate as matrix products on pixel-major (BHW, d) views, which are free for the
        # channels-last states RecurrentFCN keeps (and a copy otherwise): no concatenation, and
        # several times faster than mkldnn's 1x1 convolution here.
        a = torch.addmm(self.gate.bias, _pixels(x), weight[:, d:].T)
        if h is None:
            w_hat = torch.sigmoid(_unpixels(a, x))
            return torch.relu(x), w_hat  # w~ = 0: h = ReLU(x) exactly, w = w_hat
        a = a.addmm_(_pixels(h), weight[:, :d].T)  # in place: a fresh (BHW, d) buffer costs page faults
        return DARUUpdate.apply(_unpixels(a, x), h, w, x, self.eps, self.fused)


def _pixels(t: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> (BHW, C); a view when t is channels-last."""
    return t.permute(0, 2, 3, 1).reshape(-1, t.shape[1])


def _unpixels(a: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(BHW, C) -> (B, C, H, W) channels-last view, shaped like ``like``."""
    b, c, h, w = like.shape
    return a.view(b, h, w, c).permute(0, 3, 1, 2)


class ConvGRU(nn.Module):
    """Convolutional GRU (the paper's Table 1 baseline): k x k convolutions over [h~, x].

        z = sigmoid(Wz [h~/s, x/s]),  r = sigmoid(Wr [h~/s, x/s]),  n = s tanh(Wn [r * h~/s, x/s]),
        h = (1 - z) h~ + z n

    ``scale`` s keeps the state in the embedding's units: s = 1 is the textbook cell; the FCN's ReLU
    embedding reaches ~100, where tanh saturates, so a GRU put behind a trained FCN reads it divided by s
    (a fixed constant, not learned; near ``start_as_identity`` the candidate's gradients are then those
    of a linear layer on x, whatever s). forward(x, h~, w~) -> (h, w~): the weight state is passed through
    untouched, so both cells share one interface and one data association; None states are zeros.
    """

    def __init__(self, dim: int = 64, kernel: int = 3, scale: float = 1.0):
        super().__init__()
        if not scale > 0:
            raise ValueError(f"ConvGRU scale must be positive, got {scale}")
        self.gates = nn.Conv2d(2 * dim, 2 * dim, kernel, padding=kernel // 2)
        self.candidate = nn.Conv2d(2 * dim, dim, kernel, padding=kernel // 2)
        self.dim, self.scale = dim, float(scale)

    @torch.no_grad()
    def start_as_identity(self, update_bias: float = 0.0) -> None:
        """Gates zero but z's bias, candidate the identity on x: n = s tanh(x/s) (= x where |x| << s), and
        h = (1 - z) h~ + z n with z = sigmoid(update_bias) everywhere: update_bias 0 starts the cell as the
        running mean h = (h~ + n) / 2 of the associated states, a large one as a pass-through of x. The
        network behind a trained FCN then starts near that FCN instead of at chance."""
        d = self.dim
        nn.init.zeros_(self.gates.weight)
        nn.init.zeros_(self.gates.bias)
        self.gates.bias[:d] = update_bias  # z is the first half of the gates' channels
        nn.init.zeros_(self.candidate.weight)
        nn.init.zeros_(self.candidate.bias)
        k = self.candidate.kernel_size[0] // 2
        idx = torch.arange(d)
        self.candidate.weight[idx, d + idx, k, k] = 1.0  # output channel i reads x's channel i, centre tap

    def forward(self, x: torch.Tensor, h: torch.Tensor | None, w: torch.Tensor | None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        if h is None:
            h = torch.zeros_like(x)
        if w is None:
            w = torch.zeros_like(x)
        xs, hs = x / self.scale, h / self.scale
        z, r = torch.sigmoid(self.gates(torch.cat([hs, xs], dim=1))).chunk(2, dim=1)
        n = self.scale * torch.tanh(self.candidate(torch.cat([r * hs, xs], dim=1)))
        return (1 - z) * h + z * n, w
