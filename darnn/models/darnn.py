"""DA-RNN: the FCN with a recurrent layer (DA-RU or ConvGRU) after the second deconvolution."""
from __future__ import annotations

import torch
from torch import nn

from .fcn import FCN
from .recurrent import DARU, ConvGRU


class RecurrentFCN(nn.Module):
    """FCN encoder and embedding, a per-pixel recurrent cell, the 1x1 classifier.

    step(x, h~, w~): x (B, 3s, H, W); carried states (B, d, H', W') on the padded grid, or None for
    the first frame -> (logits (B, n, H, W), h, w). ``pad_shape`` gives H', W'.
    """

    def __init__(self, num_classes: int, streams: int = 1, width: float = 1.0, dim: int = 64, cell: str = "daru",
                 gru_scale: float = 1.0):
        super().__init__()
        self.fcn = FCN(num_classes, streams, width, dim)
        if cell == "daru":
            self.cell = DARU(dim)
        elif cell == "gru":
            self.cell = ConvGRU(dim, scale=gru_scale)
        else:
            raise ValueError(f"unknown recurrent cell {cell!r}; expected daru or gru")
        self.dim = dim

    @property
    def stride(self) -> int:
        return self.fcn.stride

    def pad_shape(self, height: int, width: int) -> tuple[int, int]:
        s = self.stride
        return height + (-height) % s, width + (-width) % s

    def step(self, x: torch.Tensor, h: torch.Tensor | None = None, w: torch.Tensor | None = None):
        e, size = self.embed(x)
        # Under bf16 autocast only the FCN part runs in bf16: the recurrence and classifier stay fp32.
        with torch.autocast(e.device.type, enabled=False):
            return self.recur(e, h, w, size)

    def embed(self, x: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int]]:
        """The FCN half: (B, 3s, H, W) -> float32 channels-last embedding (B, d, H', W') and (H, W).
        ``step`` is ``recur`` on this; one embedding can feed several recurrences (other states)."""
        e, size = self.fcn.embed(x)
        # Per-pixel states are kept channels-last (the embedding already is): the association's sparse
        # product and the DA-RU's gate then work on pixel-major views without transposing copies.
        return e.float().contiguous(memory_format=torch.channels_last), size

    def recur(self, e: torch.Tensor, h: torch.Tensor | None, w: torch.Tensor | None, size: tuple[int, int]):
        """The recurrent half on a precomputed embedding e (B, d, H', W'); None states are zeros."""
        h, w = self.cell(e, h, w)
        return self.fcn.classifier(h)[..., :size[0], :size[1]], h, w
