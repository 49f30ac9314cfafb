"""The data association's CPU kernels (``darnn.association`` holds the rule and the device-neutral torch
path), compiled by numba and cached on disk like ``scenegen.noise_kernels``. They give the torch path's
results bit for bit (tested): the same float32 comparisons, and each carried state summed over the
accepted neighbours in window order, inv * s added to zero without fused multiply-adds, as the CSR
product does. What they save is memory traffic and torch's per-op passes: the torch path builds (N, 3)
points, a padded copy of the depth and a (N, 49) float window of depths, then a CSR matrix per state
product; here each pixel is projected and its window read where it lies, in one pass, and the carry walks
its accepted neighbours. Both run over numba's threads (the caller sets their number to torch's).
Imported on first use on the CPU, so CUDA runs and imports of the package do not load numba.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, nogil=True, boundscheck=False, parallel=True)
def associate_frame(cur, prev, fx, fy, cx, cy, T, r, max_diff, u0, v0, valid):
    """``association.associate`` of one frame pair in one pass: each pixel of cur (H, W) float32 metres
    back-projected, moved by T (4, 4) float32 (frame t from t+1), projected, and its (2r+1)^2 window of
    prev (H, W) tested, as the torch path does op for op in float32. Writes u0, v0 (H W,) int64 (clamped
    as there) and valid (H W, (2r+1)^2) bool (zeros on entry). fx .. cy, max_diff float32. Rows on numba's
    threads (the caller sets their number to torch's): no (N, 3) points, no padded copy of prev."""
    h, w = cur.shape
    side = 2 * r + 1
    zero, one = np.float32(0), np.float32(1)
    ulo, uhi, vlo, vhi = np.float32(-r - 1), np.float32(w + r), np.float32(-r - 1), np.float32(h + r)
    for i in prange(h):
        for j in range(w):
            n = i * w + j
            z = cur[i, j]
            px = (np.float32(j) - cx) / fx * z
            py = (np.float32(i) - cy) / fy * z
            mx = T[0, 0] * px + T[0, 1] * py + T[0, 2] * z + T[0, 3]
            my = T[1, 0] * px + T[1, 1] * py + T[1, 2] * z + T[1, 3]
            zm = T[2, 0] * px + T[2, 1] * py + T[2, 2] * z + T[2, 3]
            ok = (z > zero) and (zm >= max_diff)
            safe = zm if ok else one
            uc = np.int64(min(max(np.rint(fx * mx / safe + cx), ulo), uhi))
            vc = np.int64(min(max(np.rint(fy * my / safe + cy), vlo), vhi))
            ok = ok and (-r <= uc < w + r) and (-r <= vc < h + r)
            uc, vc = min(max(uc, -r), w + r - 1), min(max(vc, -r), h + r - 1)
            u0[n], v0[n] = uc, vc
            if not ok:
                continue
            for dy in range(side):
                y = vc + dy - r
                for dx in range(side):
                    x = uc + dx - r
                    d = prev[y, x] if (0 <= y < h and 0 <= x < w) else zero  # outside: no depth, rejected
                    valid[n, dy * side + dx] = abs(d - zm) < max_diff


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
    # 64-channel states with 85% of the 7x7 windows accepted: 9.8 -> 8.2 ms; in fuse within the noise).
    # Four neighbours a pass over the channels: each pass opens with LLVM's run-time alias checks of the
    # four arrays, a quarter as many of them (a fuse frame's carry, paired: 0.88x)
    ah, aw = np.empty(c, np.float32), np.empty(c, np.float32)
    for i in range(n):
        m = 0
        base = v0[i] * width + u0[i]
        for j in range(k):  # branchless: every offset written, the accepted ones kept; accepted neighbours
            # lie inside the image, so flat offsets add up
            src[m] = base + dy[j] * width + dx[j]
            m += 1 if valid[i, j] else 0
        inv = np.float32(1) / np.float32(max(m, 1))
        ah[:] = 0
        aw[:] = 0
        j = 0
        while j + 3 < m:  # four neighbours a pass over the channels, each sum still in window order
            s0, s1, s2, s3 = src[j], src[j + 1], src[j + 2], src[j + 3]
            for q in range(c):
                ah[q] = (((ah[q] + inv * h[s0, q]) + inv * h[s1, q]) + inv * h[s2, q]) + inv * h[s3, q]
                aw[q] = (((aw[q] + inv * min(w[s0, q], w_max)) + inv * min(w[s1, q], w_max))
                         + inv * min(w[s2, q], w_max)) + inv * min(w[s3, q], w_max)
            j += 4
        while j < m:
            s0 = src[j]
            j += 1
            for q in range(c):
                ah[q] += inv * h[s0, q]
                aw[q] += inv * min(w[s0, q], w_max)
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
