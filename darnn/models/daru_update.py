"""The DA-RU's elementwise state update (a, h~, w~, x) -> (h, w), s = sigmoid(a), and its gradient.

    w = w~ + s,   h = ReLU((w~ h~ + s x) / w)

On a CPU this part is memory bound: every pass over four (B, 64, H, W) states costs about as much as
the arithmetic of the whole update. Two implementations of the same function:

- fused: the forward and the backward each as one kernel compiled by ``darnn.compiled``: one read of
  the inputs and one write of the outputs instead of ~8 passes forward and ~9 backward.
- eager: hand-written in-place torch ops, where compiling is unavailable or off (``DARNN_FUSED=0``);
  also what the tests compare the fused kernels against.

Gradient: the ReLU zeroes it where h = 0, and where h > 0 h equals the pre-activation q, so q need not
be stored; with gq = dL/dh [h > 0] / w: dL/ds = g_w + gq (x - h), dL/dw~ = g_w + gq (h~ - h),
dL/dh~ = gq w~, dL/dx = gq s.
"""
from __future__ import annotations

import torch

from ..compiled import Fused


def _fused_forward(a, h, w, x, eps: float):
    s = torch.sigmoid(a)
    w_new = w + s
    return torch.relu((w * h + s * x) / w_new.clamp_min(eps)), w_new


def _fused_backward(g_h, g_w, a, h, w, x, h_new, eps: float):
    s = torch.sigmoid(a)
    gq = torch.where(h_new > 0, g_h / (w + s).clamp_min(eps), 0.0)
    return (g_w + gq * (x - h_new)) * (s * (1 - s)), gq * w, g_w + gq * (h - h_new), gq * s


FORWARD, BACKWARD = Fused(_fused_forward), Fused(_fused_backward)


def _layout(t: torch.Tensor) -> torch.memory_format:
    return torch.channels_last if t.dim() == 4 and t.is_contiguous(memory_format=torch.channels_last) \
        else torch.contiguous_format


class DARUUpdate(torch.autograd.Function):
    """apply(a, h~, w~, x, eps, fused) -> (h, w); all (B, d, H, W) in one memory format. ``fused`` None
    uses the fused kernels when they are available, True/False forces a path (tests)."""

    @staticmethod
    def forward(ctx, a, h, w, x, eps: float, fused: bool | None = None):
        ctx.eps = eps
        ctx.set_materialize_grads(False)  # a clip's last w gets no gradient: no zero-filled stand-in
        if fused and not FORWARD.available:
            raise RuntimeError("fused DA-RU kernels requested but unavailable")
        if fused is not False and FORWARD.available:
            h_new, w_new = FORWARD(a, h, w, x, eps)
            ctx.fused = True
            ctx.save_for_backward(a, h, w, x, h_new)
            return h_new, w_new
        s = torch.sigmoid(a)
        w_new = w + s
        inv = w_new.clamp_min(eps).reciprocal_()
        h_new = torch.addcmul(w * h, s, x).mul_(inv).clamp_min_(0)
        ctx.fused = False
        ctx.save_for_backward(s, h, w, x, inv, h_new)
        return h_new, w_new

    @staticmethod
    def backward(ctx, g_h, g_w):
        # Incoming gradients in the states' memory format: mixed layouts make every pass strided.
        fmt = _layout(ctx.saved_tensors[1])
        if g_h is None:
            g_h = torch.zeros_like(ctx.saved_tensors[1])
        g_h = g_h.contiguous(memory_format=fmt)
        # a 0-d zero broadcasts through both implementations (the fused one compiles a variant for it)
        g_w = g_h.new_zeros(()) if g_w is None else g_w.contiguous(memory_format=fmt)
        if ctx.fused:
            a, h, w, x, h_new = ctx.saved_tensors
            grads = BACKWARD(g_h, g_w, a, h, w, x, h_new, ctx.eps)  # eager expression if it cannot compile
        else:
            grads = _eager_backward(g_h, g_w, *ctx.saved_tensors)
        return (*grads, None, None)


def _eager_backward(g_h, g_w, s, h, w, x, inv, h_new):
    # One fused torch op per line where torch has one (a bool mask times a float tensor is a slow
    # casting pass); few new buffers, because each first use of one page-faults.
    gq = torch.ops.aten.threshold_backward(g_h, h_new, 0.0).mul_(inv)  # dL/dq / w, 0 where ReLU is off
    d = torch.sub(x, h_new)
    g_a = torch.ops.aten.sigmoid_backward(torch.addcmul(g_w, gq, d), s)  # dq/ds = (x - q) / w
    g_wt = torch.addcmul(g_w, gq, torch.sub(h, h_new, out=d))  # dq/dw~ = (h~ - q) / w
    g_ht = gq * w
    return g_a, g_ht, g_wt, gq.mul_(s)  # gq is spent: its buffer becomes dL/dx
