"""Points spread over mesh surfaces (trimesh): the labelled reference points of a rendered scene."""
from __future__ import annotations

import numpy as np
import trimesh


def sample_surface_points(meshes: list[tuple[int, trimesh.Trimesh]], spacing: float = 0.005, cover: float = 0.002,
                          seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points (P, 3) spread over the meshes' surfaces, about one per ``spacing``^2 of area, and the
    class id (P,) of the mesh each came from. meshes: [(class_id, world mesh)]. Points within ``cover``
    of another mesh are dropped: they are covered (the table top under an object, where thin edges
    such as a keyboard's front would otherwise pass any depth test)."""
    rng = np.random.default_rng(seed)
    pts, cls = [], []
    for i, (class_id, mesh) in enumerate(meshes):
        n = max(int(mesh.area / spacing ** 2), 1)
        p, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2 ** 31)))
        p = np.asarray(p)
        keep = np.ones(len(p), dtype=bool)
        for j, (_, other) in enumerate(meshes):
            if j == i:
                continue
            lo, hi = other.bounds
            near = keep & np.all((p > lo - cover) & (p < hi + cover), axis=1)
            if near.any():
                _, dist, _ = trimesh.proximity.closest_point(other, p[near])
                keep[np.flatnonzero(near)[dist < cover]] = False
        pts.append(p[keep])
        cls.append(np.full(int(keep.sum()), class_id))
    return np.concatenate(pts), np.concatenate(cls)
