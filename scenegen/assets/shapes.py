"""Small builders the procedural shape families share: colours, solids of revolution, boxes."""
from __future__ import annotations

import colorsys

import numpy as np
import trimesh

_SECTIONS = 32  # segments around a solid of revolution


def _color(rng: np.random.Generator, sat=(0.3, 0.9), val=(0.3, 0.95)) -> tuple[float, float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(*sat), rng.uniform(*val))
    return (r, g, b, 1.0)


def _grey(rng: np.random.Generator, lo=0.05, hi=0.3) -> tuple[float, float, float, float]:
    v = rng.uniform(lo, hi)
    return (v, v, v, 1.0)


def _lathe(profile: list[tuple[float, float]], sections: int = _SECTIONS) -> trimesh.Trimesh:
    """Solid of revolution about +Z of a (radius, height) profile that starts and ends on the axis."""
    return trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections)


def _box(extents, centre) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m
