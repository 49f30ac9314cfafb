"""Recurrent units applied per pixel on (B, d, H, W) feature maps.

The states passed in are the *carried* states: the previous frame's states moved
to the current frame by data association (``darnn.association``), zeros where
nothing was associated (and on the first frame).
"""
from __future__ import annotations

import torch
from torch import nn


class _DARUUpdate(torch.autograd.Function):
    """The DA-RU's elementwise part, fused by hand: (a, h~, w~, x) -> (h, w) with s = sigmoid(a).

    Autograd of the plain expression keeps about 25 full-size temporaries per step; on a CPU the
    state update is memory bound, so the hand-written backward (checked by gradcheck in the tests)
    halves its cost. The ReLU zeroes the gradient where h = 0, and where h > 0, h equals the
    pre-activation q, so q need not be stored.
    """

    @staticmethod
    def forward(ctx, a, h, w, x, eps: float):
        s = torch.sigmoid(a)
        w_new = w + s
        inv = w_new.clamp_min(eps).reciprocal_()
        h_new = torch.addcmul(w * h, s, x).mul_(inv).clamp_min_(0)
        ctx.save_for_backward(s, h, w, x, inv, h_new)
        return h_new, w_new

    @staticmethod
    def backward(ctx, g_h, g_w):
        s, h, w, x, inv, h_new = ctx.saved_tensors
        # Incoming gradients in the states' memory format: mixed layouts make every pass strided.
        fmt = torch.channels_last if s.is_contiguous(memory_format=torch.channels_last) else torch.contiguous_format
        g_h, g_w = g_h.contiguous(memory_format=fmt), g_w.contiguous(memory_format=fmt)
        gq = g_h * (h_new > 0) * inv  # dL/dq / w, zero where the ReLU is off
        g_s = torch.addcmul(g_w, gq, x - h_new)  # dq/ds = (x - q) / w
        g_wt = torch.addcmul(g_w, gq, h - h_new)  # dq/dw~ = (h~ - q) / w
        return g_s * s * (1 - s), gq * w, g_wt, gq * s, None


class DARU(nn.Module):
    """Data Associated Recurrent Unit (Xiang & Fox 2017, eqs. 2-5), one unit per pixel:

        w_hat = sigmoid(W [h~, x] + b)            (W: d x 2d, as a 1x1 conv; W = 0, b = 0 at start)
        w     = w~ + w_hat
        h     = ReLU((w~ / w) * h~ + (w_hat / w) * x)
        o     = h

    forward(x, h~, w~): each (B, d, H, W), or h~ = w~ = None for zero states (the first frame, which
    then skips the h~ half of the gate) -> (h, w). w >= w_hat > 0, so the division is safe where
    w~ = 0; ``eps`` guards a sigmoid that underflows to 0.
    """

    def __init__(self, dim: int = 64, eps: float = 1e-6):
        super().__init__()
        self.gate = nn.Conv2d(2 * dim, dim, 1)
        nn.init.zeros_(self.gate.weight)
        nn.init.zeros_(self.gate.bias)
        self.dim, self.eps = dim, eps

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
        a = torch.addmm(a, _pixels(h), weight[:, :d].T)
        return _DARUUpdate.apply(_unpixels(a, x), h, w, x, self.eps)


def _pixels(t: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> (BHW, C); a view when t is channels-last."""
    return t.permute(0, 2, 3, 1).reshape(-1, t.shape[1])


def _unpixels(a: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(BHW, C) -> (B, C, H, W) channels-last view, shaped like ``like``."""
    b, c, h, w = like.shape
    return a.view(b, h, w, c).permute(0, 3, 1, 2)


class ConvGRU(nn.Module):
    """Convolutional GRU (the paper's Table 1 baseline): k x k convolutions over [h~, x].

        z = sigmoid(Wz [h~, x]),  r = sigmoid(Wr [h~, x]),  n = tanh(Wn [r * h~, x]),  h = (1 - z) h~ + z n

    forward(x, h~, w~) -> (h, w~): the weight state is passed through untouched, so both cells share
    one interface and one data association; None states are zeros.
    """

    def __init__(self, dim: int = 64, kernel: int = 3):
        super().__init__()
        self.gates = nn.Conv2d(2 * dim, 2 * dim, kernel, padding=kernel // 2)
        self.candidate = nn.Conv2d(2 * dim, dim, kernel, padding=kernel // 2)
        self.dim = dim

    def forward(self, x: torch.Tensor, h: torch.Tensor | None, w: torch.Tensor | None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        if h is None:
            h = torch.zeros_like(x)
        if w is None:
            w = torch.zeros_like(x)
        z, r = torch.sigmoid(self.gates(torch.cat([h, x], dim=1))).chunk(2, dim=1)
        n = torch.tanh(self.candidate(torch.cat([r * h, x], dim=1)))
        return (1 - z) * h + z * n, w
