"""Rendering the model surface of a TSDFVolume by ray marching (torch, any device)."""
from __future__ import annotations

from dataclasses import dataclass

import torch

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


def raycast(volume: TSDFVolume, K: torch.Tensor, pose: torch.Tensor, height: int, width: int,
            hint: torch.Tensor | None = None, fill: bool = False, near: float = 0.25, far: float = 6.0,
            max_steps: int = 512) -> ModelMaps:
    """Surface seen from ``pose`` (camera to world) with intrinsics K, at height x width.

    ``hint`` (H, W) is a depth the surface is expected near (the frame just fused): those rays first
    bracket the surface between 2 voxels before and after the hint and find the crossing by two steps
    of regula falsi. The other rays (and hinted ones whose bracket holds no crossing, e.g. at
    silhouettes, which search up to a truncation either side) march: they start where they enter the
    box, step by 0.8 x the interpolated TSDF distance (at least half a voxel; unobserved space holds 1),
    stop at the first +/- crossing and interpolate it linearly. With a hint, pixels without one are left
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
    s0, s1 = _box_interval(o, dirs, volume.origin, volume.extent)
    s0, s1 = s0.clamp_min(near), s1.clamp_max(far)
    hit_s = torch.zeros(rays_c.shape[0], device=dev)
    tsdf_at = lambda idx, s: volume.sample(o + s[:, None] * dirs[idx], "tsdf")[:, 0]  # noqa: E731
    march = (s0 < s1).nonzero().squeeze(1)
    if hint is not None:
        h = hint.to(dev, torch.float32).reshape(-1)
        hinted = ((h > 0) & (s0 < s1)).nonzero().squeeze(1)
        a, b = h[hinted] - 2 * vs, h[hinted] + 2 * vs
        va, vb = tsdf_at(hinted.repeat(2), torch.cat([a, b])).chunk(2)
        ok = (va > 0) & (va < 1) & (vb <= 0)
        for _ in range(2):  # regula falsi inside the bracket
            c = a + (b - a) * va / (va - vb).clamp_min(1e-12)
            vc = tsdf_at(hinted, c)
            front = vc > 0
            a, va = torch.where(front, c, a), torch.where(front, vc, va)
            b, vb = torch.where(front, b, c), torch.where(front, vb, vc)
        hit_s[hinted[ok]] = (a + (b - a) * va / (va - vb).clamp_min(1e-12))[ok]
        rest = hinted[~ok]  # no crossing in the bracket: search a truncation either side
        s0[rest] = torch.maximum(s0[rest], h[rest] - trunc)
        s1[rest] = torch.minimum(s1[rest], h[rest] + trunc)
        march = rest if not fill else torch.cat([rest, ((h <= 0) & (s0 < s1)).nonzero().squeeze(1)])
    _march(tsdf_at, march, s0, s1, hit_s, vs, trunc, max_steps)
    depth = hit_s.reshape(height, width)
    pts = o + hit_s[:, None] * dirs
    hit = hit_s > 0
    normals = torch.zeros_like(pts)
    if hit.any():
        p = pts[hit]
        eye = torch.eye(3, device=dev) * vs
        samples = volume.sample(torch.cat([p] + [p + e for e in eye]), "tsdf")[:, 0].view(4, -1)
        grad = samples[1:] - samples[:1]  # (3, P): normalised before transposing (strided norms are slow)
        normals[hit] = (grad / grad.square().sum(0).sqrt().clamp_min(1e-12)).T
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
