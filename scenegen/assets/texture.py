"""Procedural textures and UV maps for the procedural shape families.

Images are (H, W, 3) uint8 sRGB with row 0 at the top; UVs follow OBJ and
pyrender: v = 0 is the bottom row of the image. UVs are stored per face
corner, (F, 3, 2), so seams need no duplicated vertices and the geometry
stays watertight.
"""
from __future__ import annotations

import colorsys

import numpy as np
import trimesh


def _rgb(rng: np.random.Generator, sat=(0.3, 1.0), val=(0.2, 1.0)) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(*sat), rng.uniform(*val))) * 255


def value_noise(rng: np.random.Generator, height: int, width: int, cells: tuple[int, int]) -> np.ndarray:
    """(height, width) float in [0, 1]: random values on a (cells) grid, bilinearly interpolated, periodic in x."""
    gy, gx = cells
    grid = rng.uniform(size=(gy + 1, gx))
    y = np.linspace(0, gy, height, endpoint=False)
    x = np.linspace(0, gx, width, endpoint=False)
    y0, x0 = np.floor(y).astype(int), np.floor(x).astype(int)
    fy, fx = (y - y0)[:, None], (x - x0)[None, :]
    x1 = (x0 + 1) % gx
    top = grid[y0][:, x0] * (1 - fx) + grid[y0][:, x1] * fx
    bot = grid[y0 + 1][:, x0] * (1 - fx) + grid[y0 + 1][:, x1] * fx
    return top * (1 - fy) + bot * fy


def stripes(rng: np.random.Generator, size=(128, 256), vertical: bool | None = None) -> np.ndarray:
    """Two-colour stripes across or along the image."""
    h, w = size
    a, b = _rgb(rng), _rgb(rng)
    n = int(rng.integers(3, 12))
    vertical = bool(rng.integers(2)) if vertical is None else vertical
    coord = np.arange(w if vertical else h) * n / (w if vertical else h)
    band = (np.floor(coord).astype(int) % 2).astype(bool)
    mask = np.broadcast_to(band[None, :] if vertical else band[:, None], (h, w))
    return np.where(mask[..., None], a, b).astype(np.uint8)


def noise(rng: np.random.Generator, size=(128, 128), grain: tuple[int, int] = (8, 8), strength: float = 0.35,
          base: np.ndarray | None = None) -> np.ndarray:
    """A colour modulated by value noise (wood-like when ``grain`` is stretched)."""
    h, w = size
    base = _rgb(rng, sat=(0.2, 0.8), val=(0.35, 1.0)) if base is None else base
    n = value_noise(rng, h, w, grain) * 0.7 + value_noise(rng, h, w, (grain[0] * 4, grain[1] * 4)) * 0.3
    shade = 1.0 - strength + 2 * strength * n
    return np.clip(base[None, None] * shade[..., None], 0, 255).astype(np.uint8)


def label(rng: np.random.Generator, size=(128, 256), band: tuple[float, float] = (0.25, 0.75),
          body: np.ndarray | None = None) -> np.ndarray:
    """A wrap-around label: a coloured band (v in ``band``) with a title block and lines of fake text."""
    h, w = size
    img = np.empty((h, w, 3))
    img[:] = _rgb(rng) if body is None else body
    top, bottom = int(h * (1 - band[1])), int(h * (1 - band[0]))  # rows: row 0 is v = 1
    paper = _rgb(rng, sat=(0.0, 0.6), val=(0.6, 1.0))
    img[top:bottom] = paper
    ink = _rgb(rng, val=(0.0, 0.5))
    title_w = int(rng.integers(w // 8, w // 3))
    x0 = int(rng.integers(0, w - title_w))
    title_h = max(2, (bottom - top) // 3)
    img[top + 2: top + 2 + title_h, x0: x0 + title_w] = _rgb(rng)
    for row in range(top + 4 + title_h, bottom - 3, 4):  # "text": runs of dark blocks
        x = int(rng.integers(0, w // 4))
        while x < w - 8:
            word = int(rng.integers(3, 14))
            img[row: row + 2, x: x + word] = ink
            x += word + int(rng.integers(2, 6))
    return img.astype(np.uint8)


def cylindrical_uv(mesh: trimesh.Trimesh, v_range: tuple[float, float] | None = None) -> np.ndarray:
    """(F, 3, 2) UVs around +Z: u = angle / 2pi, v = height mapped from ``v_range`` (default: the z extent)."""
    corners = mesh.vertices[mesh.faces]  # (F, 3, 3)
    u = np.arctan2(corners[..., 1], corners[..., 0]) / (2 * np.pi) + 0.5
    on_axis = np.linalg.norm(corners[..., :2], axis=-1) < 1e-9  # a pole's angle is undefined
    known = np.where(on_axis, np.nan, u)
    with np.errstate(invalid="ignore"):
        wraps = (np.nanmax(known, axis=1) - np.nanmin(known, axis=1)) > 0.5  # faces across the seam
    u = np.where(wraps[:, None] & (u < 0.5), u + 1.0, u)
    if on_axis.any():  # a pole takes the mean angle of its face's other corners
        others = np.where(on_axis, np.nan, u)
        none = np.isnan(others).all(axis=1, keepdims=True)
        with np.errstate(invalid="ignore"):
            fill = np.nanmean(np.where(none, 0.5, others), axis=1)
        u = np.where(on_axis, fill[:, None], u)
    lo, hi = v_range if v_range is not None else (mesh.bounds[0, 2], mesh.bounds[1, 2])
    v = (corners[..., 2] - lo) / max(hi - lo, 1e-9)
    return np.stack([u, v], axis=-1)


def planar_uv(mesh: trimesh.Trimesh, axes: tuple[int, int] = (0, 1)) -> np.ndarray:
    """(F, 3, 2) UVs projected along the remaining axis, the mesh's extent mapped to [0, 1]."""
    corners = mesh.vertices[mesh.faces]
    lo, hi = mesh.bounds[0, list(axes)], mesh.bounds[1, list(axes)]
    return (corners[..., list(axes)] - lo) / np.maximum(hi - lo, 1e-9)
