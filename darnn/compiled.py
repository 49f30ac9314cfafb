"""Fused kernels: pure torch functions compiled by ``torch.compile`` (inductor) on first use.

On a CPU, per-pixel and per-voxel work written as eager torch ops is memory bound: every op is one
pass over arrays of 10^5-10^7 elements. Compiled, a function's elementwise ops, gathers and
reductions become a few fused loops. ``Fused(fn)`` calls the compiled ``fn`` (dynamic shapes: one
compilation serves every image and batch size; inductor caches it on disk, so later processes start
in about a second) and falls back to calling ``fn`` eagerly, with one warning, where compilation is
unavailable or fails (no C++ compiler, an unsupported device). ``DARNN_FUSED=0`` switches every
fused kernel off (eager ops, same results to float rounding).
"""
from __future__ import annotations

import functools
import os
import warnings

import torch


def enabled() -> bool:
    return os.environ.get("DARNN_FUSED", "1") != "0"


class Fused:
    def __init__(self, fn):
        self.fn = fn
        self._compiled = None
        self._failed = False
        functools.update_wrapper(self, fn)

    @property
    def available(self) -> bool:
        """Whether calls run compiled (as far as is known before the first one)."""
        return enabled() and not self._failed

    def __call__(self, *args, **kwargs):
        if self.available:
            try:
                if self._compiled is None:
                    self._compiled = torch.compile(self.fn, dynamic=True)
                return self._compiled(*args, **kwargs)
            except Exception as e:  # the eager function computes the same
                self._failed = True
                warnings.warn(f"{self.fn.__qualname__}: compiled kernel unavailable ({type(e).__name__}: "
                              f"{str(e)[:200]}); running eager torch ops", RuntimeWarning, stacklevel=2)
        return self.fn(*args, **kwargs)
