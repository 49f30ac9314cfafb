"""The depth noise models' per-pixel kernels (``scenegen.noise`` holds the models, their constants and the
calls), compiled by numba and cached on disk (beside this module, or in numba's user cache; about 3 s the
first time, 0.4 s to load): a few loops a row instead of some forty numpy planes, which had cost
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
    """(H, W) bool: the projector, f b pixel-metres to the camera's right, does not light the pixel (below).
    Each row's projector columns first (a loop that vectorises), then the scan from the right."""
    h, w = z.shape
    out = np.zeros((h, w), np.bool_)
    col = np.empty(w, np.float32)
    for v in range(h):
        zr = z[v]
        for u in range(w):
            col[u] = F(u) - fb / zr[u] if zr[u] > 0 else np.inf  # no depth: covers nothing, never shadowed
        right_min = np.inf  # the least projector column of the pixels right of u
        for u in range(w - 1, -1, -1):
            out[v, u] = (zr[u] > 0) & (right_min < col[u] - F(0.5))
            right_min = min(right_min, col[u])
    return out


# The two models' kernels below work a row at a time in two or three loops: the gathers (the normal table
# at each 16-bit uniform, the laterally shifted depth) in one, the arithmetic in loops free of them, which
# LLVM vectorises (one loop with both stayed scalar: the whole Kinect v1 model, noise.apply, took 5.4-6.2 ms a
# 640x480 frame that way and takes 3.0-3.3 ms so, measured side by side in one process on a 2-core Zen 5).
# The shifted pixel is rounded as floor(x + 1/2) after clamping to the image (ties go up, not to even),
# and indexed unsigned, so no negative-index test is left in the loop.

@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST, inline="always")
def _shifted_row(z, v, uni_u, uni_v, table, sigma, out):
    """Row v of z (H, W) laterally shifted by (n_u, n_v) sigma[u] pixels into out (W,), nearest pixel,
    clamped to the image; n_u, n_v the table's normals at the row's uniforms uni_u, uni_v (W,) uint16:
    the lateral noise both models share."""
    h, w = z.shape
    half, zero, wm, hm, fv = F(0.5), F(0), F(w - 1), F(h - 1), F(v)
    for u in range(w):
        x = min(max(F(u) + table[uni_u[u]] * sigma[u], zero), wm)
        y = min(max(fv + table[uni_v[u]] * sigma[u], zero), hm)
        out[u] = z[np.uintp(y + half), np.uintp(x + half)]


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST)
def kinect(z, theta, near, far, shadowed, uni, table, lateral, axial, bf_step, k_range, max_angle, edge_step):
    """The Kinect v1 model's per-pixel part: z (H, W) clean depth, theta its incidence, near and far its
    windows' depth range (a step of over edge_step near within the window loses the depth: the dot pattern
    straddles two surfaces), shadowed (H, W) where the projector does not light it, uni (3, H, W) uint16
    uniforms; float32 constants."""
    h, w = z.shape
    out = np.empty((h, w), np.float32)
    zero, half, tiny = F(0), F(0.5), F(1e-6)
    a0, a1, scale = lateral
    s0, s1, z0, s2 = axial
    lat, r2, d, na = np.empty(w, F), np.empty(w, F), np.empty(w, F), np.empty(w, F)  # one row's planes
    for v in range(h):
        th = theta[v]
        for u in range(w):
            t = min(th[u], MAX_T)
            ratio = t / (HALF_PI - t)
            lat[u] = (a0 + a1 * ratio) * scale
            r2[u] = ratio * ratio
        _shifted_row(z, v, uni[0, v], uni[1, v], table, lat, d)
        u2 = uni[2, v]
        for u in range(w):
            na[u] = table[u2[u]]
        zr, nr, fr, sr, o = z[v], near[v], far[v], shadowed[v], out[v]
        for u in range(w):
            dd = d[u]
            sigma = s0 + s1 * (dd - z0) * (dd - z0) + s2 / np.sqrt(max(dd, tiny)) * r2[u]
            dd += na[u] * sigma
            k = np.floor(bf_step / max(dd, tiny) + half)  # disparity bf / z in steps, rounded
            lost = sr[u] | (fr[u] - nr[u] > edge_step * nr[u])
            keep = (zr[u] > zero) & (not lost) & (th[u] <= max_angle) & (dd > zero)
            o[u] = bf_step / k if keep & (k >= k_range[0]) & (k <= k_range[1]) else zero
    return out


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST)
def azure(z, near, far, color, dark, uni, table, sigma_l, axial, flying_span, hole_span):
    """The Azure model's per-pixel part: z (H, W) clean depth, near and far its 3x3 windows' depth range,
    color (H, W, 3) uint8, too dark to measure where 299 R + 587 G + 114 B < dark (integers: exact, and no
    matrix product, whose BLAS threads spun on the other render worker's core), uni (4, H, W) uint16
    uniforms; float32 constants."""
    h, w = z.shape
    out = np.empty((h, w), np.float32)
    zero, half, s0, s1, z0 = F(0), F(0.5), axial[0], axial[1], axial[2]
    lat = np.full(w, sigma_l)
    d, na = np.empty(w, np.float32), np.empty(w, np.float32)
    bright = np.empty(w, np.bool_)
    for v in range(h):
        _shifted_row(z, v, uni[0, v], uni[1, v], table, lat, d)
        u2, cr = uni[2, v], color[v]
        for u in range(w):
            na[u] = table[u2[u]]
            bright[u] = np.int32(cr[u, 0]) * 299 + np.int32(cr[u, 1]) * 587 + np.int32(cr[u, 2]) * 114 >= dark
        u3, zr, nr, fr, o = uni[3, v], z[v], near[v], far[v], out[v]
        for u in range(w):
            dd = d[u]
            lit = dd > zero  # a pixel that takes a missing neighbour's depth stays missing
            dd += na[u] * (s0 + s1 * max(dd - z0, zero))
            span = fr[u] - nr[u]  # the window holds the pixel's own depth where it counts
            # a flying pixel: somewhere between the window's surfaces
            fly = nr[u] + (F(u3[u]) + half) * F(1 / 65536) * span
            dd = fly if span > flying_span * nr[u] else dd
            ok = (zr[u] > zero) & bright[u] & lit & (span <= hole_span) & (dd > zero)
            o[u] = dd if ok else zero
    return out
