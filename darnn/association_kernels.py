"""The data association's CPU kernels (``darnn.association`` holds the rule and the device-neutral torch
path), compiled by numba and cached on disk like ``scenegen.noise_kernels``. They give the torch path's
results bit for bit (tested): the same float32 comparisons, and each carried state summed over the
accepted neighbours in window order, inv * s added to zero without fused multiply-adds, as the CSR
product does. What they save is memory traffic: the torch path builds a (N, 49) float window of depths,
then a CSR matrix per state product; here each pixel's window is read where it lies. The carry runs
over numba's threads (``carry_mean_parallel``; the caller sets their number to torch's).
Imported on first use on the CPU, so CUDA runs and imports of the package do not load numba.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, nogil=True, boundscheck=False)
def window_test(padded, top_left, zm, ok, wp, side, max_diff):
    """(N, side^2) bool: offset k of pixel n accepted, |d - zm[n]| < max_diff and ok[n], d the depth at
    offset k of the window whose top-left flat index is top_left[n] in padded (flat, rows of wp).
    padded (P,) float32, top_left (N,) int64, zm (N,) float32, ok (N,) bool; max_diff float32."""
    n = top_left.shape[0]
    valid = np.zeros((n, side * side), np.bool_)
    for i in range(n):
        if not ok[i]:
            continue
        z, base = zm[i], top_left[i]
        for dy in range(side):
            row = base + dy * wp
            for dx in range(side):
                valid[i, dy * side + dx] = abs(padded[row + dx] - z) < max_diff
    return valid


@njit(cache=True, nogil=True, boundscheck=False)
def carry_mean(valid, u0, v0, width, dy, dx, h, w, w_max, out_h, out_w):
    """out_h[n] = mean of h over pixel n's accepted neighbours, out_w the same of min(w, w_max); zeros
    where none is accepted. valid (N, K) bool; u0, v0 (N,) int64 the window centres; dy, dx (K,) int64
    offsets; h, w, out_h, out_w (N, C) float32, pixel-major; width the image's, w_max float32."""
    n, k = valid.shape
    c = h.shape[1]
    src = np.empty(k, np.int64)
    # the sums in arrays of the kernel's own, written out once a pixel: accumulated in out_h and out_w, which
    # LLVM cannot tell apart from h and w, every neighbour's row went back to memory (a 160x128 frame of
    # 64-channel states with 85% of the 7x7 windows accepted: 9.8 -> 8.2 ms; in fuse within the noise)
    ah, aw = np.empty(c, np.float32), np.empty(c, np.float32)
    for i in range(n):
        m = 0
        for j in range(k):  # accepted neighbours lie inside the image, so flat offsets add up
            if valid[i, j]:
                src[m] = (v0[i] + dy[j]) * width + u0[i] + dx[j]
                m += 1
        inv = np.float32(1) / np.float32(max(m, 1))
        ah[:] = 0
        aw[:] = 0
        for j in range(m):
            hs, ws = h[src[j]], w[src[j]]
            for q in range(c):
                ah[q] += inv * hs[q]
                aw[q] += inv * min(ws[q], w_max)
        oh, ow = out_h[i], out_w[i]
        for q in range(c):
            oh[q] = ah[q]
            ow[q] = aw[q]



@njit(cache=True, nogil=True, boundscheck=False, parallel=True)
def carry_mean_parallel(valid, u0, v0, width, dy, dx, h, w, w_max, out_h, out_w):
    """``carry_mean`` over numba's threads, 512 pixels a task (each pixel's sum in the same order: the
    same numbers). In ``fuse`` on 2 cores: 4.7-4.9 ms a 160x128 frame of 64-channel states against 5.7-6.7
    on one thread, whose partner core sat in torch's OpenMP wait."""
    n = valid.shape[0]
    for b in prange((n + 511) // 512):
        lo, hi = b * 512, min(n, b * 512 + 512)
        carry_mean(valid[lo:hi], u0[lo:hi], v0[lo:hi], width, dy, dx, h, w, w_max, out_h[lo:hi], out_w[lo:hi])
