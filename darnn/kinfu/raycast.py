"""Rendering the model surface of a TSDF volume, dense or block-sparse, by ray marching (torch, any device).

The ray kernels are written once against a TSDF lookup ``at([x, y, z]) -> values`` and compiled for
the dense grid (``_trilinear``) and for the sparse blocks (``sparse.sparse_trilinear``, by either block lookup)."""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch

from ..compiled import Fused
from .sparse import SparseTSDFVolume, sorted_lookup, sparse_trilinear, table_lookup
from .volume import TSDFVolume


@dataclass
class ModelMaps:
    depth: torch.Tensor  # (H, W) z-depth in the camera, 0 where no surface was hit
    vertices: torch.Tensor  # (H, W, 3) world points of the surface
    normals: torch.Tensor  # (H, W, 3) world unit normals (TSDF gradient, towards free space)
    K: torch.Tensor  # (3, 3) the intrinsics they were cast with

    @property
    def valid(self) -> torch.Tensor:
        return self.depth > 0


def _box_interval(o: torch.Tensor, d: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor):
    """Ray parameters (P,) where rays o + s d (d: (P, 3)) enter and leave the box [lo, hi]."""
    inv = 1.0 / torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)
    a, b = (lo - o) * inv, (hi - o) * inv
    return torch.minimum(a, b).amax(-1), torch.maximum(a, b).amin(-1)


def _trilinear(tsdf: torch.Tensor, origin: torch.Tensor, vs: float, p: list[torch.Tensor]) -> torch.Tensor:
    """TSDF (nz, ny, nx) at world points p = [x, y, z] (each of one shape, e.g. (P,)), trilinear between voxel centres, the
    corners outside the grid counting as 0: what ``TSDFVolume.sample(..., "tsdf")`` (grid_sample with
    zero padding) gives, written as gathers so that a compiled caller fuses it."""
    nz, ny, nx = tsdf.shape
    flat = tsdf.reshape(-1)
    g = [(p[i] - origin[i]) / vs for i in range(3)]
    lo = [gi.floor() for gi in g]
    f = [gi - li for gi, li in zip(g, lo)]
    lo = [li.long() for li in lo]
    out = torch.zeros_like(g[0])
    for cz in (0, 1):
        for cy in (0, 1):
            for cx in (0, 1):
                x, y, z = lo[0] + cx, lo[1] + cy, lo[2] + cz
                inside = (x >= 0) & (x < nx) & (y >= 0) & (y < ny) & (z >= 0) & (z < nz)
                idx = ((z.clamp(0, nz - 1) * ny + y.clamp(0, ny - 1)) * nx + x.clamp(0, nx - 1))
                wgt = ((f[0] if cx else 1 - f[0]) * (f[1] if cy else 1 - f[1]) * (f[2] if cz else 1 - f[2]))
                val = flat.index_select(0, idx.reshape(-1)).view(idx.shape)
                out = out + torch.where(inside, val, 0.0) * wgt
    return out


def _bracket(lookup, vs: float, o, dirs, hint):
    """Rays o + s dirs (dirs (P, 3)) with an expected depth ``hint`` (P,): the TSDF crossing inside
    [hint - 2 voxels, hint + 2 voxels] by two steps of regula falsi. Returns (s (P,), ok (P,)): ok where
    the bracket holds a + to - crossing."""
    d = [dirs[:, i] for i in range(3)]
    at = lambda s: lookup([o[i] + s * d[i] for i in range(3)])  # noqa: E731
    a, b = hint - 2 * vs, hint + 2 * vs
    va, vb = at(a), at(b)
    ok = (va > 0) & (va < 1) & (vb <= 0)
    for _ in range(2):
        c = a + (b - a) * va / (va - vb).clamp_min(1e-12)
        vc = at(c)
        front = vc > 0
        a, va = torch.where(front, c, a), torch.where(front, vc, va)
        b, vb = torch.where(front, b, c), torch.where(front, vb, vc)
    return a + (b - a) * va / (va - vb).clamp_min(1e-12), ok


def _first(lookup, vs: float, o, dirs, s0, s1, n: int):
    """Rays o + s dirs (dirs (R, 3)) sampled at n points half a voxel apart from s0 (R,), up to s1 (R,):
    the first sample behind a surface (TSDF <= 0) ends the ray, and the crossing is interpolated from the
    sample before it (the ray's start where it is the first). What ``_march`` finds with its minimum step
    everywhere: over a window of two truncations that is ~33 samples, one batched lookup instead of a
    loop of small ones. Returns (s (R,), found (R,))."""
    r = s0.shape[0]
    s = s0[:, None] + (0.5 * vs) * torch.arange(n, device=s0.device, dtype=s0.dtype)[None, :]  # (R, n)
    # the lookups on flat (R n,) rows: compiled, the (R, n) layout made one loop per corner over a 2-D
    # index space that ran 5-6x slower per sample (1,900 rays of 33 samples: 8 ms against 1.4)
    flat = s.reshape(-1)
    val = lookup([o[i] + flat * dirs[:, i:i + 1].expand(r, n).reshape(-1) for i in range(3)]).view(r, n)
    behind = (val <= 0) & (s < s1[:, None])
    found = behind.any(1)
    j = behind.int().argmax(1, keepdim=True)  # the first sample behind a surface
    jp = (j - 1).clamp_min(0)
    b, sb = val.gather(1, j), s.gather(1, j)
    a = torch.where(j > 0, val.gather(1, jp), 1.0)
    sa = s.gather(1, jp)
    return (sa + (sb - sa) * a / (a - b).clamp_min(1e-12))[:, 0], found


def _normals(lookup, vs: float, p):
    """Unit normals (3, P) at world points p (3, P) from forward differences of the TSDF (one voxel)."""
    pts = [p[0], p[1], p[2]]
    here = lookup(pts)
    grad = [lookup([pts[j] + (vs if j == i else 0.0) for j in range(3)]) - here for i in range(3)]
    norm = (grad[0] * grad[0] + grad[1] * grad[1] + grad[2] * grad[2]).sqrt().clamp_min(1e-12)
    return torch.stack([gi / norm for gi in grad])


# the kernels on the dense grid (tsdf (nz, ny, nx), origin (3,)) ...
@Fused
def _bracketed_crossing(tsdf, origin, vs: float, o, dirs, hint):
    return _bracket(lambda p: _trilinear(tsdf, origin, vs, p), vs, o, dirs, hint)


@Fused.dynamic("n")
def _first_crossing(tsdf, origin, vs: float, o, dirs, s0, s1, n: int):
    return _first(lambda p: _trilinear(tsdf, origin, vs, p), vs, o, dirs, s0, s1, n)


@Fused
def _gradient_normals(tsdf, origin, vs: float, p):
    return _normals(lambda q: _trilinear(tsdf, origin, vs, q), vs, p)


# ... and on the sparse blocks, by either block lookup (sparse.BlockIndex.lookup_args): the sorted keys and
# their slots, or the neighbour table over the blocks' box; flat: the TSDF (slots x 512,)
@Fused
def _bracketed_crossing_sorted(keys, slots, flat, vs: float, o, dirs, hint):
    return _bracket(lambda p: sparse_trilinear(sorted_lookup(keys, slots), flat, vs, p, 1.0), vs, o, dirs, hint)


@Fused.dynamic("n")
def _first_crossing_sorted(keys, slots, flat, vs: float, o, dirs, s0, s1, n: int):
    return _first(lambda p: sparse_trilinear(sorted_lookup(keys, slots), flat, vs, p, 1.0), vs, o, dirs, s0, s1, n)


@Fused
def _gradient_normals_sorted(keys, slots, flat, vs: float, p):
    return _normals(lambda q: sparse_trilinear(sorted_lookup(keys, slots), flat, vs, q, 1.0), vs, p)


@Fused.on_cpu("darnn.kinfu.cpu_kernels:bracketed_crossing")
def _bracketed_crossing_table(table, bmin, dims, flat, vs: float, o, dirs, hint):
    return _bracket(lambda p: sparse_trilinear(table_lookup(table, bmin, dims), flat, vs, p, 1.0), vs, o, dirs, hint)


@Fused.dynamic("n", cpu="darnn.kinfu.cpu_kernels:first_crossing")
def _first_crossing_table(table, bmin, dims, flat, vs: float, o, dirs, s0, s1, n: int):
    return _first(lambda p: sparse_trilinear(table_lookup(table, bmin, dims), flat, vs, p, 1.0), vs, o, dirs, s0, s1, n)


@Fused.on_cpu("darnn.kinfu.cpu_kernels:gradient_normals")
def _gradient_normals_table(table, bmin, dims, flat, vs: float, p):
    return _normals(lambda q: sparse_trilinear(table_lookup(table, bmin, dims), flat, vs, q, 1.0), vs, p)


def _kernels(volume):
    """(bracketed crossing, first crossing, normals) bound to a volume's TSDF."""
    vs = volume.cfg.voxel_size
    if isinstance(volume, SparseTSDFVolume):
        kind, lookup = volume.index.lookup_args()
        args = (*lookup, volume.tsdf, vs)
        fns = ((_bracketed_crossing_table, _first_crossing_table, _gradient_normals_table) if kind == "table" else
               (_bracketed_crossing_sorted, _first_crossing_sorted, _gradient_normals_sorted))
    else:
        args = (volume.grid[0], volume.origin, vs)
        fns = (_bracketed_crossing, _first_crossing, _gradient_normals)
    return tuple(functools.partial(f, *args) for f in fns)


def raycast(volume: TSDFVolume | SparseTSDFVolume, K: torch.Tensor, pose: torch.Tensor, height: int, width: int,
            hint: torch.Tensor | None = None, fill: bool = False, near: float = 0.25, far: float = 6.0,
            max_steps: int = 512) -> ModelMaps:
    """Surface seen from ``pose`` (camera to world) with intrinsics K, at height x width.

    ``hint`` (H, W) is a depth the surface is expected near (the frame just fused): those rays first
    bracket the surface between 2 voxels before and after the hint and find the crossing by two steps
    of regula falsi; hinted rays whose bracket holds no crossing (e.g. at silhouettes) are sampled half a
    voxel apart up to a truncation either side of the hint. The other rays march: they start where they
    enter the box, step by 0.8 x the interpolated TSDF distance (at least half a voxel; unobserved space
    holds 1), stop at the first +/- crossing and interpolate it linearly. With a hint, pixels without one are left
    empty unless ``fill``: tracking uses only the pixels the fused frame measured, and marching the
    others through empty space is most of the cost. Normals are forward differences of the TSDF at the hit.
    """
    dev = volume.device
    K = K.to(dev, torch.float32)
    pose = pose.to(dev, torch.float32)
    vs, trunc = volume.cfg.voxel_size, volume.cfg.truncation
    v, u = torch.meshgrid(torch.arange(height, device=dev, dtype=torch.float32),
                          torch.arange(width, device=dev, dtype=torch.float32), indexing="ij")
    rays_c = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)], -1).reshape(-1, 3)
    dirs = rays_c @ pose[:3, :3].T  # world directions; the ray parameter s is the camera z-depth
    o = pose[:3, 3]
    s0, s1 = _box_interval(o, dirs, volume.origin, volume.extent)  # sparse: the allocated blocks' box
    s0, s1 = s0.clamp_min(near), s1.clamp_max(far)
    bracketed, first_crossing, gradient_normals = _kernels(volume)
    hit_s = torch.zeros(rays_c.shape[0], device=dev)
    tsdf_at = lambda idx, s: volume.sample(o + s[:, None] * dirs[idx], "tsdf")[:, 0]  # noqa: E731
    if hint is None:
        march = (s0 < s1).nonzero().squeeze(1)
    else:
        h = hint.to(dev, torch.float32).reshape(-1)
        hinted = ((h > 0) & (s0 < s1)).nonzero().squeeze(1)
        hs, ok = bracketed(o, dirs.index_select(0, hinted), h.index_select(0, hinted))
        hit_s[hinted[ok]] = hs[ok]
        rest = hinted[~ok]  # no crossing in the bracket: search a truncation either side, densely
        if rest.numel():
            lo = torch.maximum(s0.index_select(0, rest), h.index_select(0, rest) - trunc)
            hi = torch.minimum(s1.index_select(0, rest), h.index_select(0, rest) + trunc)
            hs, found = first_crossing(o, dirs.index_select(0, rest), lo, hi, int(math.ceil(2 * trunc / (0.5 * vs))) + 1)
            hit_s[rest[found]] = hs[found]
        march = ((h <= 0) & (s0 < s1)).nonzero().squeeze(1) if fill else hinted[:0]
    _march(tsdf_at, march, s0, s1, hit_s, vs, trunc, max_steps)
    depth = hit_s.reshape(height, width)
    pts = o + hit_s[:, None] * dirs
    hit = hit_s > 0
    normals = torch.zeros_like(pts)
    if hit.any():
        normals[hit] = gradient_normals(pts[hit].T.contiguous()).T
    pts = torch.where(hit[:, None], pts, torch.zeros_like(pts))
    return ModelMaps(depth, pts.reshape(height, width, 3), normals.reshape(height, width, 3), K)


def _march(tsdf_at, active: torch.Tensor, s0: torch.Tensor, s1: torch.Tensor, hit_s: torch.Tensor,
           vs: float, trunc: float, max_steps: int) -> None:
    """Sphere-tracing-like march of the rays ``active`` over [s0, s1]; writes crossings into hit_s."""
    s = s0[active]
    prev_val = torch.ones_like(s)
    prev_s = s.clone()
    for _ in range(max_steps):
        if active.numel() == 0:
            break
        val = tsdf_at(active, s)
        crossed = (prev_val > 0) & (val <= 0)
        if crossed.any():
            a, b = prev_val[crossed], val[crossed]
            hit_s[active[crossed]] = prev_s[crossed] + (s[crossed] - prev_s[crossed]) * a / (a - b).clamp_min(1e-12)
        step = (0.8 * val * trunc).clamp_min(0.5 * vs)
        keep = (val > 0) & (s + step < s1[active])  # any sample behind a surface ends the ray
        active, prev_val, prev_s = active[keep], val[keep], s[keep]
        s = (s + step)[keep]
