"""The depth noise models' per-pixel kernels (``scenegen.noise`` holds the models, their constants and the
calls), compiled by numba and cached on disk (beside this module, or in numba's user cache; about 3 s the
first time, 0.4 s to load): one pass over the frame instead of some forty numpy planes, which had cost
about 20 ms a 640x480 frame under two render workers, more than the 10% of a frame's time the noise may add.
Imported only where noise is on, so a clean render worker does not load numba.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# LLVM may contract and reorder the arithmetic (3-4x faster loops, which vectorise); NaN and inf keep their
# meaning (missing depth is 0, and the shadow's running minimum starts at inf).
_FAST = {"contract", "arcp", "nsz", "reassoc"}

F = np.float32
HALF_PI, MAX_T = F(math.pi / 2), F(math.radians(89.0))  # t = min(theta, 89 degrees) keeps the ratio finite
ACOS = tuple(F(c) for c in (-0.0012624911, 0.0066700901, -0.0170881256, 0.0308918810, -0.0501743046,
                              0.0889789874, -0.2145988016, 1.5707963050))  # Abramowitz & Stegun 4.4.46


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST)
def incidence(z, a, b, fx, fy):
    """The incidence angle (H, W) float32 radians of depth z (H, W) metres, a (W,) and b (H,) the rays'
    slopes, fx, fy float32: pi/2 unless the pixel and its 4 neighbours have depth (the border takes its
    inner neighbour's). With r = (a, b, 1) the ray, the cross product of the central differences of the
    back-projected points reduces to n = (-A, -B, a A + b B + C), A = fx (z_r - z_l)(z_d + z_u),
    B = fy (z_r + z_l)(z_d - z_u), C = (z_r + z_l)(z_d + z_u), and n . r = C. Branch-free float32, so that
    the rows vectorise."""
    h, w = z.shape
    out = np.full((h, w), HALF_PI)
    if h < 3 or w < 3:
        return out
    zero, one = F(0), F(1)
    for v in range(1, h - 1):
        bv = b[v]
        for u in range(1, w - 1):
            zc, zl, zr, zu, zd = z[v, u], z[v, u - 1], z[v, u + 1], z[v - 1, u], z[v + 1, u]
            s, t = zr + zl, zd + zu
            big_a, big_b, c = fx * (zr - zl) * t, fy * (zd - zu) * s, s * t
            m = a[u] * big_a + bv * big_b + c
            cos = c / np.sqrt((big_a * big_a + big_b * big_b + m * m) * (a[u] * a[u] + bv * bv + one))
            cos = min(max(cos, zero), one)  # in [0, 1]: C > 0 where it counts
            p = ACOS[0]
            for k in range(1, 8):
                p = p * cos + ACOS[k]
            ok = (zc > zero) & (zl > zero) & (zr > zero) & (zu > zero) & (zd > zero)
            out[v, u] = np.sqrt(one - cos) * p if ok else HALF_PI  # acos, |error| <= 2e-8 rad (A & S)
    for v in range(h):  # the border: its inner neighbour's angle where it has depth itself
        for u in range(0, w, 1 if v == 0 or v == h - 1 else w - 1):
            vi, ui = min(max(v, 1), h - 2), min(max(u, 1), w - 2)
            out[v, u] = out[vi, ui] if z[v, u] > zero else HALF_PI
    return out


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST)
def shadow(z, fb):
    """(H, W) bool: the projector, f b pixel-metres to the camera's right, does not light the pixel (below)."""
    h, w = z.shape
    out = np.zeros((h, w), np.bool_)
    for v in range(h):
        right_min = np.inf  # the least projector column of the pixels right of u
        for u in range(w - 1, -1, -1):
            if z[v, u] > 0:
                col = u - fb / z[v, u]
                out[v, u] = right_min < col - 0.5
                right_min = min(right_min, col)
    return out


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST, inline="always")
def shifted(z, v, u, n_u, n_v, sigma):
    """The depth at pixel (v, u) of z (H, W) moved by (n_u, n_v) sigma pixels, nearest, clamped to the image:
    the lateral noise both models share (n_u, n_v the N(0, 1) draws)."""
    h, w = z.shape
    uu = min(max(int(np.rint(F(u) + n_u * sigma)), 0), w - 1)
    vv = min(max(int(np.rint(F(v) + n_v * sigma)), 0), h - 1)
    return z[vv, uu]


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST)
def kinect(z, theta, lost, uni, table, lateral, axial, bf_step, k_range, max_angle):
    """The Kinect v1 model's per-pixel part: z (H, W) clean depth, theta its incidence, lost (H, W) where
    the projector's shadow or a step takes the depth, uni (3, H, W) uint16 uniforms; float32 constants."""
    h, w = z.shape
    out = np.empty((h, w), np.float32)
    zero = F(0)
    a0, a1, scale = lateral
    s0, s1, z0, s2 = axial
    for v in range(h):
        for u in range(w):
            t = min(theta[v, u], MAX_T)
            ratio = t / (HALF_PI - t)
            d = shifted(z, v, u, table[uni[0, v, u]], table[uni[1, v, u]], (a0 + a1 * ratio) * scale)
            sigma = s0 + s1 * (d - z0) * (d - z0) + s2 / np.sqrt(max(d, F(1e-6))) * ratio * ratio
            d += table[uni[2, v, u]] * sigma
            k = np.rint(bf_step / max(d, F(1e-6)))  # disparity bf / z in steps
            keep = (z[v, u] > zero) & (not lost[v, u]) & (theta[v, u] <= max_angle) & (d > zero)
            out[v, u] = bf_step / k if keep & (k >= k_range[0]) & (k <= k_range[1]) else zero
    return out


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST)
def azure(z, near, far, keep, uni, table, sigma_l, axial, flying_span, hole_span):
    """The Azure model's per-pixel part: z (H, W) clean depth, near and far its 3x3 windows' depth range,
    keep (H, W) where a surface is bright enough, uni (4, H, W) uint16 uniforms; float32 constants."""
    h, w = z.shape
    out = np.empty((h, w), np.float32)
    zero, half, s0, s1, z0 = F(0), F(0.5), axial[0], axial[1], axial[2]
    for v in range(h):
        for u in range(w):
            d = shifted(z, v, u, table[uni[0, v, u]], table[uni[1, v, u]], sigma_l)
            lit = d > zero  # a pixel that takes a missing neighbour's depth stays missing
            d += table[uni[2, v, u]] * (s0 + s1 * max(d - z0, zero))
            span = far[v, u] - near[v, u]  # the window holds the pixel's own depth where it counts
            # a flying pixel: somewhere between the window's surfaces
            fly = near[v, u] + (F(uni[3, v, u]) + half) * F(1 / 65536) * span
            d = fly if span > flying_span * near[v, u] else d
            ok = (z[v, u] > zero) & keep[v, u] & lit & (span <= hole_span) & (d > zero)
            out[v, u] = d if ok else zero
    return out
