"""The sparse volume's integration on the CPU in one kernel (numba; ``sparse.SparseTSDFVolume.integrate``
holds the torch path, which CUDA and the Bayesian label rule run). Per touched block, each of its 512
voxels is projected, its depth read (bilinear where the 4 pixels agree, as ``volume._depth_at``), and its
TSDF, weight and class probabilities updated in place: no (V,) planes of sdf, pixels and masks, no
``nonzero`` over them, no gathers and scatters of the kept voxels. The arithmetic is the torch path's, op
for op in float32 without fused multiply-adds (torch.lerp's two-sided formula included), so the map is the
compiled kernels' bit for bit (tested; the eager ops differ from both by float rounding). A block runs in
four loops over its voxels: the projections (arithmetic only), the depth gathers alone, the TSDF update
(arithmetic and selects, on views of the block's rows), then the labels of the voxels within the band.
The first and third LLVM vectorises (AVX-512 / AVX2): the third needs the gathers out of it and the
rows as views of their own, which tell LLVM that its stores do not alias the scratch (one loop with
branches and gathers had compiled scalar, about 2x slower without labels). Blocks run on numba's threads
(the caller sets their number to torch's).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

NO_LABELS, PROBABILITIES, CLASS_IDS = 0, 1, 2  # what ``obs`` holds


@njit(inline="always")
def _sel(c, a, b):
    """a where c else b: both computed, a select instead of a branch (what lets a loop vectorise)."""
    return a if c else b


@njit(cache=True, nogil=True, boundscheck=False)
def _block(b, tsdf, weight, probs, lweight, slots, corner, offsets, flat, h, w, fx, fy, cx, cy, trunc, max_w,
           band, obs_p, obs_i, cap, mode, bilinear, seen, pixs, fus, fvs, i00s, zz, g, lab):
    """Block b's voxels; seen .. zz and lab (512,) and g (5 arrays of (512,)) are its scratch. Returns the
    voxels updated."""
    nv, c = offsets.shape[1], probs.shape[1]
    tiny, one, zero, half = np.float32(1e-6), np.float32(1), np.float32(0), np.float32(0.5)
    wm2, hm2, wf, hf = np.float32(w - 2), np.float32(h - 2), np.float32(w), np.float32(h)
    halft = half * trunc
    c0, c1, c2 = corner[0, b], corner[1, b], corner[2, b]
    ox, oy, oz = offsets[0], offsets[1], offsets[2]
    for j in range(nv):  # the projections and their pixels: arithmetic only (vectorised)
        z = c2 + oz[j]
        zs = max(z, tiny)
        uf = (c0 + ox[j]) / zs * fx + cx
        vf = (c1 + oy[j]) / zs * fy + cy
        u, v = np.rint(uf), np.rint(vf)  # half to even, as torch.round
        seen[j] = (z > zero) & (u >= zero) & (u < wf) & (v >= zero) & (v < hf)
        pixs[j] = np.int64(min(max(v, zero), hf - one)) * w + np.int64(min(max(u, zero), wf - one))
        u0 = min(max(np.floor(uf), zero), wm2)
        v0 = min(max(np.floor(vf), zero), hm2)
        fus[j] = min(max(uf - u0, zero), one)
        fvs[j] = min(max(vf - v0, zero), one)
        i00s[j] = np.int64(v0 * wf + u0)
        zz[j] = z
    g0, g1, g2, g3, g4 = g
    if bilinear:
        for j in range(nv):  # the gathers alone
            i00 = i00s[j]
            g0[j], g1[j], g2[j], g3[j], g4[j] = flat[pixs[j]], flat[i00], flat[i00 + 1], flat[i00 + w], flat[i00 + w + 1]
    else:
        for j in range(nv):
            g0[j] = flat[pixs[j]]
    base = slots[b] * nv
    rows_t, rows_w = tsdf[base:base + nv], weight[base:base + nv]
    kept = 0
    for j in range(nv):  # depth, sdf and the TSDF update: arithmetic and selects (vectorised)
        d = g0[j]
        if bilinear:  # torch.lerp: from the nearer end; used where the 4 pixels agree
            fu, fv, d00, d01, d10, d11 = fus[j], fvs[j], g1[j], g2[j], g3[j], g4[j]
            lo = min(min(d00, d01), min(d10, d11))
            hi = max(max(d00, d01), max(d10, d11))
            top = _sel(fu < half, d00 + fu * (d01 - d00), d01 - (d01 - d00) * (one - fu))
            bot = _sel(fu < half, d10 + fu * (d11 - d10), d11 - (d11 - d10) * (one - fu))
            mid = _sel(fv < half, top + fv * (bot - top), bot - (bot - top) * (one - fv))
            d = _sel((lo > zero) & (hi - lo < halft), mid, d)
        sdf = d - zz[j]
        keep = seen[j] & (d > zero) & (sdf >= -trunc)
        t, wt = rows_t[j], rows_w[j]
        rows_t[j] = _sel(keep, (t * wt + min(sdf / trunc, one)) / (wt + one), t)
        rows_w[j] = _sel(keep, min(wt + one, max_w), wt)
        lab[j] = keep & (abs(sdf) < band)
        kept += 1 if keep else 0
    if mode == NO_LABELS:
        return kept
    for j in range(nv):  # the labels of the kept voxels within the band
        if not lab[j]:
            continue
        i, pix = base + j, pixs[j]
        lw = lweight[i]
        if mode == PROBABILITIES:
            for q in range(c):
                probs[i, q] = (probs[i, q] * lw + obs_p[pix, q]) / (lw + one)
        else:  # a class id's one-hot row (an id outside [0, C): all zeros, no label)
            cls = obs_i[pix]
            for q in range(c):
                probs[i, q] = (probs[i, q] * lw + (one if cls == q else zero)) / (lw + one)
        lweight[i] = min(lw + one, cap)
    return kept


@njit(cache=True, nogil=True, boundscheck=False)
def pixel_rows(planes, out):
    """out (N, C) = planes (C, N).T, float32: a frame's class probabilities pixel-major, as label fusion
    reads them (``volume.pixel_major``)."""
    c, n = planes.shape
    for i in range(n):
        for q in range(c):
            out[i, q] = planes[q, i]


@njit(cache=True, nogil=True, boundscheck=False, parallel=True)
def integrate_blocks(tsdf, weight, probs, lweight, slots, corner, offsets, depth, fx, fy, cx, cy, trunc, max_w,
                     band, obs_p, obs_i, cap, mode, bilinear):
    """Fuse depth (H, W) float32 metres into the blocks at storage slots (M,) int64, in place: tsdf, weight
    (slots x 512,) float32; probs (slots x 512, C) and lweight (slots x 512,) float32 (with mode NO_LABELS
    any (1, 1) and (1,)). corner (3, M): each block's first voxel in camera coordinates; offsets (3, 512):
    its voxels relative to it; fx .. max_w, band, cap float32. obs_p (H W, C) float32 probabilities (mode
    PROBABILITIES) or obs_i (H W,) int64 class ids (CLASS_IDS). Returns the number of voxels updated."""
    m, nv = slots.shape[0], offsets.shape[1]
    h, w = depth.shape
    flat = depth.ravel()
    counts = np.zeros(m, np.int64)
    for b in prange(m):
        seen, pixs, i00s = np.empty(nv, np.bool_), np.empty(nv, np.int64), np.empty(nv, np.int64)
        fus, fvs, zz = np.empty(nv, np.float32), np.empty(nv, np.float32), np.empty(nv, np.float32)
        g = (np.empty(nv, np.float32), np.empty(nv, np.float32), np.empty(nv, np.float32), np.empty(nv, np.float32),
             np.empty(nv, np.float32))  # separate arrays (one (5, 512) buffer ran slower)
        lab = np.empty(nv, np.bool_)
        counts[b] = _block(b, tsdf, weight, probs, lweight, slots, corner, offsets, flat, h, w, fx, fy, cx, cy, trunc,
                           max_w, band, obs_p, obs_i, cap, mode, bilinear, seen, pixs, fus, fvs, i00s, zz, g, lab)
    return counts.sum()
