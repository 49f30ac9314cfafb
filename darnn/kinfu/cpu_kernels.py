"""The CPU path of tracking and of the block-sparse map's raycast, allocation and labels, as numba kernels.

Each kernel computes what its torch function (``darnn.compiled.Fused``) computes, which it replaces on the
CPU (``Fused(..., cpu=...)``): the depth pyramid's bilateral filter and block means, ICP's vertex and normal
rows and its normal equations, the band's block keys, the ray crossings and normals on the neighbour
table, and the classes at points; two more serve the map's allocation outside ``Fused`` (``band_box_keys``,
``table_insert``). Compiled torch serves them too, but loading its saved kernels imports
torch's compiler (``torch._dynamo`` and ``torch._inductor``: 1.0-1.5 s of a 60-frame ``fuse`` on two
cores, more than the rest of its warm-up); numba loads these from its disk cache in milliseconds, so a
CPU ``fuse`` on the sparse map (with the integration kernel, ``sparse_kernels``) imports no compiler.

The arithmetic is the torch functions' in float32, op for op and without fused multiply-adds, so results
agree to the last bit or to the exp's rounding (torch and LLVM round exp differently); the normal
equations sum in float64 over fixed chunks of points (the same answer on any number of threads), where
torch sums in float32. Per-pixel and per-ray loops run on numba's threads (the caller's ``Fused`` sets
their number to torch's). Importing this module imports numba: only CPU calls do.
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit, prange

from .sparse import BITS, OFFSET  # passed to the kernels, not read as globals: numba would freeze them into
#                                    its cache, which follows this file only

F = np.float32
ZERO, ONE, HALF = F(0), F(1), F(0.5)
TINY = F(1e-12)
CHUNKS = 32  # the normal equations' partial sums: fixed, so the sum does not depend on the thread count
_OPTS = dict(cache=True, nogil=True, boundscheck=False)


def _f32(t: torch.Tensor) -> np.ndarray:
    return t.detach().to(torch.float32).contiguous().numpy()


def _arrays(*tensors: torch.Tensor) -> tuple:
    """The tensors as contiguous numpy arrays of their own dtypes (views where they already are)."""
    return tuple(t.detach().contiguous().numpy() for t in tensors)


# ---- the depth pyramid (preprocess._bilateral, _block_mean)

# exp in the filter's weights as arithmetic that LLVM vectorises (numba's np.exp calls libm one value at a
# time: 3x slower than the compiled torch kernel's vector exp here): x = n ln2 + r, |r| <= ln2 / 2, Cephes'
# expf polynomial of r (within 2 ulp of the exact value), times 2^n made from its exponent bits. The
# arguments are <= 0; below -87, where float32 exp underflows, the value is exp(-87) = 1.6e-38, a weight
# nothing notices.
LOG2E, LN2_HI, LN2_LO = F(1.44269504088896341), F(0.693359375), F(-2.12194440e-4)


@njit(inline="always")
def _exp_poly(x):
    """(e^r, n) with x = n ln2 + r for x in [-87, 0]: exp(x) = e^r 2^n."""
    x = max(x, F(-87.0))
    n = np.rint(x * LOG2E)
    r = x - n * LN2_HI - n * LN2_LO
    p = F(1.9875691500e-4)
    p = p * r + F(1.3981999507e-3)
    p = p * r + F(8.3334519073e-3)
    p = p * r + F(4.1665795894e-2)
    p = p * r + F(1.6666665459e-1)
    p = p * r + F(5.0000001201e-1)
    return p * r * r + r + ONE, n


@njit(parallel=True, **_OPTS)
def _bilateral_nb(padded, radius, spatial, c, out):
    h, w = out.shape
    side = 2 * radius + 1
    for i in prange(h):
        num, den = np.zeros(w, F), np.zeros(w, F)
        poly, bits = np.empty(w, F), np.empty(w, np.int32)
        scale = bits.view(np.float32)  # 2^n, as float32 bits (exponent n + 127)
        centre = padded[i + radius, radius:radius + w]
        for dy in range(side):  # the neighbours in the torch function's order, a row of pixels at a time
            for dx in range(side):
                sp = spatial[dy * side + dx]
                row = padded[i + dy, dx:dx + w]
                for j in range(w):
                    diff = row[j] - centre[j]
                    p, n = _exp_poly(diff * diff * c)
                    poly[j] = p
                    bits[j] = (np.int32(n) + 127) << 23
                for j in range(w):
                    nb = row[j]
                    wgt = poly[j] * scale[j] * (sp if nb > ZERO else ZERO)
                    num[j] = num[j] + wgt * nb
                    den[j] = den[j] + wgt
        for j in range(w):
            out[i, j] = num[j] / max(den[j], TINY) if centre[j] > ZERO else ZERO


def bilateral(padded: torch.Tensor, radius: int, sigma_space: float, sigma_depth: float) -> torch.Tensor:
    r = torch.arange(-radius, radius + 1, dtype=torch.float64)
    d2 = (r[:, None] ** 2 + r[None, :] ** 2).reshape(-1)
    spatial = (-d2 / (2 * sigma_space ** 2)).to(torch.float32).exp()  # torch's exp, as the torch function's
    out = np.empty((padded.shape[0] - 2 * radius, padded.shape[1] - 2 * radius), F)
    _bilateral_nb(_f32(padded), radius, spatial.numpy(), F(-0.5 / sigma_depth ** 2), out)
    return torch.from_numpy(out)


@njit(parallel=True, **_OPTS)
def _block_mean_nb(depth, max_diff, out):
    h2, w2 = out.shape
    for i in prange(h2):
        for j in range(w2):
            ref = depth[2 * i, 2 * j]
            total, count = ZERO, ZERO
            for dy in range(2):
                for dx in range(2):  # the top-left pixel first, as the torch function adds them
                    b = depth[2 * i + dy, 2 * j + dx]
                    if b > ZERO and abs(b - ref) < max_diff and ref > ZERO:
                        total = total + b
                        count = count + ONE
            out[i, j] = total / max(count, ONE)


def block_mean(depth: torch.Tensor, max_diff: float) -> torch.Tensor:
    out = np.empty((depth.shape[0] // 2, depth.shape[1] // 2), F)
    _block_mean_nb(_f32(depth), F(max_diff), out)
    return torch.from_numpy(out)


# ---- ICP (icp._frame_rows, _normal_equations)

@njit(inline="always")
def _vertex(depth, i, j, fx, fy, cx, cy):
    z = depth[i, j]
    return (F(j) - cx) / fx * z, (F(i) - cy) / fy * z, z


@njit(parallel=True, **_OPTS)
def _frame_rows_nb(depth, fx, fy, cx, cy, rows, ok):
    h, w = depth.shape
    for i in prange(h):
        for j in range(w):
            k = i * w + j
            p0, p1, p2 = _vertex(depth, i, j, fx, fy, cx, cy)
            r0, r1, r2 = _vertex(depth, i, j + 1, fx, fy, cx, cy) if j + 1 < w else (ZERO, ZERO, ZERO)
            d0, d1, d2 = _vertex(depth, i + 1, j, fx, fy, cx, cy) if i + 1 < h else (ZERO, ZERO, ZERO)
            ax, ay, az = r0 - p0, r1 - p1, r2 - p2
            bx, by, bz = d0 - p0, d1 - p1, d2 - p2
            c0, c1, c2 = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            norm = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            good = p2 > ZERO and r2 > ZERO and d2 > ZERO and norm > TINY  # the padding fails the last row, column
            sign = -ONE if c0 * p0 + c1 * p1 + c2 * p2 > ZERO else ONE  # towards the camera
            scale = sign / max(norm, TINY) if good else ZERO
            rows[0, k], rows[1, k], rows[2, k] = p0, p1, p2
            rows[3, k], rows[4, k], rows[5, k] = c0 * scale, c1 * scale, c2 * scale
            ok[k] = good


def frame_rows(depth: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    h, w = depth.shape
    k = _f32(K)
    rows, ok = np.empty((6, h * w), F), np.empty(h * w, np.bool_)
    _frame_rows_nb(_f32(depth), k[0, 0], k[1, 1], k[0, 2], k[1, 2], rows, ok)
    return torch.from_numpy(rows), torch.from_numpy(ok)


@njit(inline="always")
def _pair(C, src, src_n, table, mvalid, k, fx, fy, cx, cy, h, w, dmax2, cos_max):
    """Point k's projective association (the torch function's arithmetic, op for op): whether the pair is
    accepted, and its Jacobian row [q x n, n, r]."""
    s0, s1, s2 = src[0, k], src[1, k], src[2, k]
    q0 = C[0, 0] * s0 + C[0, 1] * s1 + C[0, 2] * s2 + C[0, 3]
    q1 = C[1, 0] * s0 + C[1, 1] * s1 + C[1, 2] * s2 + C[1, 3]
    q2 = C[2, 0] * s0 + C[2, 1] * s1 + C[2, 2] * s2 + C[2, 3]
    z = max(q2, F(1e-9))
    u = np.rint(q0 / z * fx + cx)  # half to even, as torch.round
    v = np.rint(q1 / z * fy + cy)
    wf, hf = F(w), F(h)
    inside = (q2 > ZERO) & (u >= ZERO) & (u < wf) & (v >= ZERO) & (v < hf)
    pix = np.int64(min(max(v, ZERO), hf - ONE)) * w + np.int64(min(max(u, ZERO), wf - ONE))
    e0, e1, e2 = q0 - table[0, pix], q1 - table[1, pix], q2 - table[2, pix]
    n0, n1, n2 = table[3, pix], table[4, pix], table[5, pix]
    t0, t1, t2 = src_n[0, k], src_n[1, k], src_n[2, k]
    dot = ((C[0, 0] * t0 + C[0, 1] * t1 + C[0, 2] * t2) * n0 + (C[1, 0] * t0 + C[1, 1] * t1 + C[1, 2] * t2) * n1
           + (C[2, 0] * t0 + C[2, 1] * t1 + C[2, 2] * t2) * n2)
    good = inside & mvalid[pix] & (e0 * e0 + e1 * e1 + e2 * e2 < dmax2) & (dot > cos_max)
    return good, q1 * n2 - q2 * n1, q2 * n0 - q0 * n2, q0 * n1 - q1 * n0, n0, n1, n2, e0 * n0 + e1 * n1 + e2 * n2


@njit(parallel=True, **_OPTS)
def _normal_equations_nb(C, src, src_n, table, mvalid, fx, fy, cx, cy, h, w, dmax2, cos_max):
    n = src.shape[1]
    part = np.zeros((CHUNKS, 29))  # per chunk: the 28 sums, then the pair count
    step = (n + CHUNKS - 1) // CHUNKS
    for ch in prange(CHUNKS):
        # the upper triangle of [J r]^T [J r], one float64 accumulator an entry (registers, not memory)
        s00 = s01 = s02 = s03 = s04 = s05 = s06 = s11 = s12 = s13 = s14 = s15 = s16 = s22 = 0.0
        s23 = s24 = s25 = s26 = s33 = s34 = s35 = s36 = s44 = s45 = s46 = s55 = s56 = s66 = 0.0
        count = 0.0
        for k in range(ch * step, min(n, (ch + 1) * step)):
            good, j0, j1, j2, j3, j4, j5, j6 = _pair(C, src, src_n, table, mvalid, k, fx, fy, cx, cy, h, w, dmax2,
                                                     cos_max)
            if not good:
                continue
            j0, j1, j2, j3 = np.float64(j0), np.float64(j1), np.float64(j2), np.float64(j3)
            j4, j5, j6 = np.float64(j4), np.float64(j5), np.float64(j6)
            s00 += j0 * j0; s01 += j0 * j1; s02 += j0 * j2; s03 += j0 * j3; s04 += j0 * j4; s05 += j0 * j5
            s06 += j0 * j6
            s11 += j1 * j1; s12 += j1 * j2; s13 += j1 * j3; s14 += j1 * j4; s15 += j1 * j5; s16 += j1 * j6
            s22 += j2 * j2; s23 += j2 * j3; s24 += j2 * j4; s25 += j2 * j5; s26 += j2 * j6
            s33 += j3 * j3; s34 += j3 * j4; s35 += j3 * j5; s36 += j3 * j6
            s44 += j4 * j4; s45 += j4 * j5; s46 += j4 * j6
            s55 += j5 * j5; s56 += j5 * j6
            s66 += j6 * j6
            count += 1.0
        out = part[ch]
        out[0], out[1], out[2], out[3], out[4], out[5], out[6] = s00, s01, s02, s03, s04, s05, s06
        out[7], out[8], out[9], out[10], out[11], out[12], out[13] = s11, s12, s13, s14, s15, s16, s22
        out[14], out[15], out[16], out[17], out[18], out[19], out[20] = s23, s24, s25, s26, s33, s34, s35
        out[21], out[22], out[23], out[24], out[25], out[26], out[27] = s36, s44, s45, s46, s55, s56, s66
        out[28] = count
    return part.sum(axis=0)


def normal_equations(C, src, src_n, table, mvalid, Km, h: int, w: int, dmax2: float, cos_max: float):
    k = _f32(Km)
    total = _normal_equations_nb(_f32(C), _f32(src), _f32(src_n), _f32(table), *_arrays(mvalid), k[0, 0], k[1, 1],
                                 k[0, 2], k[1, 2], int(h), int(w), F(dmax2), F(cos_max))
    return torch.from_numpy(total[:28].astype(F)), torch.tensor(int(total[28]))  # the torch function's dtypes


# ---- the band's blocks (sparse._band_block_keys, _band_keys) and the neighbour table's writes

@njit(inline="always")
def _band_block(depth, i, j, k, fx, fy, cx, cy, pose, lin, vs):
    """Block indices of the band's k-th sample of pixel (i, j): its nearest voxel's block (floor of a
    rounded coordinate over 8: an arithmetic shift)."""
    x, y = (F(j) - cx) / fx, (F(i) - cy) / fy
    s = depth[i, j] + lin[k]
    b0 = np.int64(np.rint(((pose[0, 0] * x + pose[0, 1] * y + pose[0, 2]) * s + pose[0, 3]) / vs)) >> 3
    b1 = np.int64(np.rint(((pose[1, 0] * x + pose[1, 1] * y + pose[1, 2]) * s + pose[1, 3]) / vs)) >> 3
    b2 = np.int64(np.rint(((pose[2, 0] * x + pose[2, 1] * y + pose[2, 2]) * s + pose[2, 3]) / vs)) >> 3
    return b0, b1, b2


@njit(inline="always")
def _pack(b0, b1, b2, bits, offset):
    """sparse.pack of one block's indices."""
    return ((b0 + offset) << (2 * bits)) | ((b1 + offset) << bits) | (b2 + offset)


@njit(parallel=True, **_OPTS)
def _band_block_keys_nb(depth, fx, fy, cx, cy, pose, lin, vs, bits, offset, keys):
    h, w = depth.shape
    for i in prange(h):
        for k in range(5):
            for j in range(w):
                out = (k * h + i) * w + j
                if depth[i, j] > ZERO:
                    b0, b1, b2 = _band_block(depth, i, j, k, fx, fy, cx, cy, pose, lin, vs)
                    keys[out] = _pack(b0, b1, b2, bits, offset)
                else:
                    keys[out] = -1


def _band_args(depth, K, pose, vs, trunc):
    k = _f32(K)
    lin = torch.linspace(-trunc, trunc, 5, dtype=torch.float32).numpy()  # torch's linspace, as the torch function's
    return _f32(depth), k[0, 0], k[1, 1], k[0, 2], k[1, 2], _f32(pose[:3]), lin, F(vs)


def band_block_keys(depth, K, pose, vs: float, trunc: float) -> torch.Tensor:
    keys = np.empty(5 * depth.numel(), np.int64)
    _band_block_keys_nb(*_band_args(depth, K, pose, vs, trunc), BITS, OFFSET, keys)
    return torch.from_numpy(keys)


@njit(parallel=True, **_OPTS)
def _band_box_marks_nb(depth, fx, fy, cx, cy, pose, lin, vs, bmin, dims, marks):
    """Marks (X Y Z,) bool of the box cells the band's samples fall in (rows on numba's threads: two
    threads may mark one cell, both with True); returns the samples with depth outside the box."""
    h, w = depth.shape
    outside = np.zeros(h, np.int64)
    for i in prange(h):
        for k in range(5):
            for j in range(w):
                if depth[i, j] > ZERO:
                    b0, b1, b2 = _band_block(depth, i, j, k, fx, fy, cx, cy, pose, lin, vs)
                    r0, r1, r2 = b0 - bmin[0], b1 - bmin[1], b2 - bmin[2]
                    if 0 <= r0 < dims[0] and 0 <= r1 < dims[1] and 0 <= r2 < dims[2]:
                        marks[(r0 * dims[1] + r1) * dims[2] + r2] = True
                    else:
                        outside[i] += 1
    return outside.sum()


@njit(**_OPTS)
def _marked_keys_nb(marks, bmin, dims, bits, offset):
    """The keys (sparse.pack) of the marked cells, ascending (cells run x slowest, z fastest: as keys)."""
    keys = np.empty(marks.sum(), np.int64)
    yz = dims[1] * dims[2]
    m = 0
    for c in range(marks.shape[0]):
        if marks[c]:
            b0, b1, b2 = c // yz + bmin[0], (c % yz) // dims[2] + bmin[1], c % dims[2] + bmin[2]
            keys[m] = _pack(b0, b1, b2, bits, offset)
            m += 1
    return keys


def band_box_keys(depth, K, pose, vs: float, trunc: float, bmin, dims) -> torch.Tensor | None:
    """``sparse._band_keys`` within the neighbour table's box in two kernels: the keys (M,) int64 of the
    band's blocks, ascending, as the torch path's cells, marks and packing give them; None when a sample
    falls outside the box (the caller sorts the keys instead). No (5 H W,) cells in between."""
    bmin, dims = _arrays(bmin, dims)
    marks = np.zeros(int(dims.prod()), np.bool_)
    if _band_box_marks_nb(*_band_args(depth, K, pose, vs, trunc), bmin, dims, marks):
        return None
    return torch.from_numpy(_marked_keys_nb(marks, bmin, dims, BITS, OFFSET))


@njit(**_OPTS)
def _table_insert_nb(table, r, slots, dims):
    for n in range(r.shape[0]):
        for k in range(8):  # the base blocks whose neighbour k this block is
            b0, b1, b2 = r[n, 0] - (k & 1), r[n, 1] - ((k >> 1) & 1), r[n, 2] - (k >> 2)
            table[((b2 * dims[1] + b1) * dims[0] + b0) * 8 + k] = slots[n]


def table_insert(table, r, slots, dims) -> None:
    """In place, ``sparse.BlockIndex._update_table``'s writes: new blocks at r (M, 3) int64 from the box's
    first block (each inside it and 1 past its low end), their slots (M,), into table (X Y Z 8,) int32."""
    _table_insert_nb(table.numpy(), *_arrays(r, slots.to(torch.int32), dims))


# ---- trilinear lookups on the neighbour table (sparse._TableLookup, sparse_trilinear)

@njit(inline="always")
def _cell(table, bmin, dims, vs, x, y, z):
    """The trilinear cell of world point (x, y, z): its neighbour-table row, whether its base block lies in
    the table's box, its first voxel's local indices, whether they are their block's last, and the fractions."""
    gx, gy, gz = x / vs, y / vs, z / vs
    lx, ly, lz = np.floor(gx), np.floor(gy), np.floor(gz)
    fx, fy, fz = gx - lx, gy - ly, gz - lz
    ix, iy, iz = np.int64(lx), np.int64(ly), np.int64(lz)
    r0, r1, r2 = (ix >> 3) - bmin[0], (iy >> 3) - bmin[1], (iz >> 3) - bmin[2]
    inside = 0 <= r0 < dims[0] and 0 <= r1 < dims[1] and 0 <= r2 < dims[2]
    r0, r1, r2 = min(max(r0, 0), dims[0] - 1), min(max(r1, 0), dims[1] - 1), min(max(r2, 0), dims[2] - 1)
    row = ((r2 * dims[1] + r1) * dims[0] + r0) * 8
    return row, inside, ix & 7, iy & 7, iz & 7, fx, fy, fz


@njit(inline="always")
def _corner(table, row, inside, ax, ay, az, fx, fy, fz, k):
    """Corner k (x the lowest bit) of a cell: its flat storage index, whether it is allocated, its weight."""
    cx, cy, cz = k & 1, (k >> 1) & 1, k >> 2
    sx, sy, sz = cx if ax == 7 else 0, cy if ay == 7 else 0, cz if az == 7 else 0  # 1: in the next block
    slot = np.int64(table[row + sz * 4 + sy * 2 + sx])
    vx, vy, vz = ax + cx - 8 * sx, ay + cy - 8 * sy, az + cz - 8 * sz
    wgt = (fx if cx else ONE - fx) * (fy if cy else ONE - fy) * (fz if cz else ONE - fz)
    return max(slot, 0) * 512 + (vz * 8 + vy) * 8 + vx, inside and slot >= 0, wgt


@njit(inline="always")
def _tsdf_at(table, bmin, dims, flat, vs, x, y, z):
    """TSDF trilinear at world point (x, y, z); unallocated corners count as 1 (unobserved)."""
    row, inside, ax, ay, az, fx, fy, fz = _cell(table, bmin, dims, vs, x, y, z)
    out = ZERO
    for k in range(8):
        idx, ok, wgt = _corner(table, row, inside, ax, ay, az, fx, fy, fz, k)
        term = (flat[idx] if ok else ONE) * wgt
        out = term if k == 0 else out + term
    return out


@njit(parallel=True, **_OPTS)
def _bracketed_crossing_nb(table, bmin, dims, flat, vs, o, dirs, hint, s_out, ok_out):
    for p in prange(dirs.shape[0]):
        d0, d1, d2 = dirs[p, 0], dirs[p, 1], dirs[p, 2]
        a, b = hint[p] - F(2) * vs, hint[p] + F(2) * vs
        va = _tsdf_at(table, bmin, dims, flat, vs, o[0] + a * d0, o[1] + a * d1, o[2] + a * d2)
        vb = _tsdf_at(table, bmin, dims, flat, vs, o[0] + b * d0, o[1] + b * d1, o[2] + b * d2)
        ok_out[p] = va > ZERO and va < ONE and vb <= ZERO
        for _ in range(2):  # regula falsi
            c = a + (b - a) * va / max(va - vb, TINY)
            vc = _tsdf_at(table, bmin, dims, flat, vs, o[0] + c * d0, o[1] + c * d1, o[2] + c * d2)
            if vc > ZERO:
                a, va = c, vc
            else:
                b, vb = c, vc
        s_out[p] = a + (b - a) * va / max(va - vb, TINY)


def bracketed_crossing(table, bmin, dims, flat, vs: float, o, dirs, hint):
    n = dirs.shape[0]
    s, ok = np.empty(n, F), np.empty(n, np.bool_)
    _bracketed_crossing_nb(*_arrays(table, bmin, dims, flat), F(vs), _f32(o), _f32(dirs), _f32(hint), s, ok)
    return torch.from_numpy(s), torch.from_numpy(ok)


@njit(parallel=True, **_OPTS)
def _first_crossing_nb(table, bmin, dims, flat, vs, o, dirs, s0, s1, n, s_out, found):
    half = HALF * vs
    for r in prange(dirs.shape[0]):
        d0, d1, d2 = dirs[r, 0], dirs[r, 1], dirs[r, 2]
        start = s0[r]
        prev_v, prev_s = ONE, start  # before the first sample: the ray's start, as free space
        found[r] = False
        s_out[r] = start
        for j in range(n):
            s = start + half * F(j)
            v = _tsdf_at(table, bmin, dims, flat, vs, o[0] + s * d0, o[1] + s * d1, o[2] + s * d2)
            if v <= ZERO and s < s1[r]:  # the first sample behind a surface ends the ray
                s_out[r] = prev_s + (s - prev_s) * prev_v / max(prev_v - v, TINY)
                found[r] = True
                break
            prev_v, prev_s = v, s


def first_crossing(table, bmin, dims, flat, vs: float, o, dirs, s0, s1, n: int):
    r = dirs.shape[0]
    s, found = np.empty(r, F), np.empty(r, np.bool_)
    _first_crossing_nb(*_arrays(table, bmin, dims, flat), F(vs), _f32(o), _f32(dirs), _f32(s0), _f32(s1), int(n), s,
                       found)
    return torch.from_numpy(s), torch.from_numpy(found)


@njit(parallel=True, **_OPTS)
def _gradient_normals_nb(table, bmin, dims, flat, vs, p, out):
    for k in prange(p.shape[1]):
        x, y, z = p[0, k], p[1, k], p[2, k]
        here = _tsdf_at(table, bmin, dims, flat, vs, x, y, z)
        g0 = _tsdf_at(table, bmin, dims, flat, vs, x + vs, y, z) - here
        g1 = _tsdf_at(table, bmin, dims, flat, vs, x, y + vs, z) - here
        g2 = _tsdf_at(table, bmin, dims, flat, vs, x, y, z + vs) - here
        norm = max(np.sqrt(g0 * g0 + g1 * g1 + g2 * g2), TINY)
        out[0, k], out[1, k], out[2, k] = g0 / norm, g1 / norm, g2 / norm


def gradient_normals(table, bmin, dims, flat, vs: float, p):
    out = np.empty((3, p.shape[1]), F)
    _gradient_normals_nb(*_arrays(table, bmin, dims, flat), F(vs), _f32(p), out)
    return torch.from_numpy(out)


# ---- classes at points (sparse._corners_table, _corner_labels)

@njit(parallel=True, **_OPTS)
def _corners_nb(table, bmin, dims, vs, x, y, z, idx, wgt):
    for s in prange(x.shape[0]):
        row, inside, ax, ay, az, fx, fy, fz = _cell(table, bmin, dims, vs, x[s], y[s], z[s])
        for k in range(8):
            i, ok, w = _corner(table, row, inside, ax, ay, az, fx, fy, fz, k)
            idx[k, s], wgt[k, s] = i, w if ok else ZERO


def corners(table, bmin, dims, vs: float, x, y, z):
    n = x.shape[0]
    idx, wgt = np.empty((8, n), np.int64), np.empty((8, n), F)
    _corners_nb(*_arrays(table, bmin, dims), F(vs), _f32(x), _f32(y), _f32(z), idx, wgt)
    return torch.from_numpy(idx), torch.from_numpy(wgt)


@njit(parallel=True, **_OPTS)
def _corner_labels_nb(probs, idx, wgt, out):
    c = probs.shape[1]
    for s in prange(idx.shape[1]):
        best, arg, total = ZERO, 0, ZERO
        for q in range(c):
            v = probs[idx[0, s], q] * wgt[0, s]
            for k in range(1, 8):  # sparse_trilinear's order of the corners: the same sums
                v = v + probs[idx[k, s], q] * wgt[k, s]
            if q == 0 or v > best:  # the first of equal maxima, as argmax
                best, arg = v, q
            total = total + v
        out[s] = arg if total > F(1e-6) else -1


def corner_labels(probs, idx, wgt) -> torch.Tensor:
    out = np.empty(idx.shape[1], np.int64)
    _corner_labels_nb(_f32(probs), *_arrays(idx), _f32(wgt), out)
    return torch.from_numpy(out)
