"""Evaluating and exporting the semantic map: 3D point precision and recall, 2D labels, the labelled mesh."""
from __future__ import annotations

import numpy as np
import torch
import trimesh

from .volume import TSDFVolume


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


def scene_centre(meshes: list) -> tuple[float, float, float]:
    """Centre of the union of the meshes' bounding boxes ([(anything, mesh)]): the default TSDF box centre."""
    lo = np.min([m.bounds[0] for _, m in meshes], axis=0)
    hi = np.max([m.bounds[1] for _, m in meshes], axis=0)
    return tuple(float(v) for v in (lo + hi) / 2)


def visible(points: np.ndarray, depths: list[np.ndarray], poses: np.ndarray, K: np.ndarray,
            tolerance: float = 0.005) -> np.ndarray:
    """(P,) bool: the point projects into some frame where the frame's depth is within ``tolerance``
    of the point's (the paper's visibility test). depths: [(H, W)] metres; poses (N, 4, 4) camera to world."""
    seen = np.zeros(len(points), dtype=bool)
    for depth, pose in zip(depths, poses):
        cam = (points - pose[:3, 3]) @ pose[:3, :3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.round(cam[:, 0] / z * K[0, 0] + K[0, 2])
            v = np.round(cam[:, 1] / z * K[1, 1] + K[1, 2])
        h, w = depth.shape
        ok = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = np.zeros(len(points))
        d[ok] = depth[v[ok].astype(int), u[ok].astype(int)]
        seen |= ok & (d > 0) & (np.abs(d - z) < tolerance)
    return seen


def precision_recall(truth: np.ndarray, predicted: np.ndarray, class_ids: list[int]) -> dict[int, dict]:
    """Per class: precision = |pred c and true c| / |pred c|, recall = ... / |true c| (NaN when the
    denominator is 0), and the counts (``points`` true, ``predicted``, ``correct``) so that several
    videos pool exactly; predicted -1 means unlabelled (counts against recall only)."""
    out = {}
    for c in class_ids:
        tp = int(((truth == c) & (predicted == c)).sum())
        n_pred, n_true = int((predicted == c).sum()), int((truth == c).sum())
        out[c] = {"precision": tp / n_pred if n_pred else float("nan"),
                  "recall": tp / n_true if n_true else float("nan"), "points": n_true, "predicted": n_pred,
                  "correct": tp}
    return out


def point_labels(volume: TSDFVolume, points: np.ndarray, chunk: int = 200_000) -> np.ndarray:
    """Map labels (P,) of world points, -1 where the map has none."""
    out = []
    for i in range(0, len(points), chunk):
        p = torch.as_tensor(points[i:i + chunk], dtype=torch.float32, device=volume.device)
        out.append(volume.labels_at(p).cpu().numpy())
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def semantic_mesh(volume: TSDFVolume, colours: np.ndarray | None = None) -> trimesh.Trimesh:
    """Marching cubes of the TSDF's zero level over observed voxels, in world metres; vertices coloured
    by their map class (colours: (C, 3) uint8, grey where unlabelled) when the map has labels."""
    from skimage.measure import marching_cubes

    tsdf = volume.tsdf.cpu().numpy()
    observed = volume.weight.cpu().numpy() > 0
    if not (observed.any() and tsdf[observed].min() < 0 < tsdf[observed].max()):
        return trimesh.Trimesh()
    verts, faces, _, _ = marching_cubes(tsdf, level=0.0, mask=observed)
    world = volume.origin.cpu().numpy() + volume.cfg.voxel_size * verts[:, ::-1]  # (z, y, x) -> x, y, z
    # skimage orders faces for increasing values outward; the TSDF grows towards free space, so flip
    mesh = trimesh.Trimesh(world, faces[:, ::-1], process=False)
    if volume.probs is not None and colours is not None:
        lab = point_labels(volume, world)
        rgb = np.where(lab[:, None] >= 0, colours[np.clip(lab, 0, None)], 128).astype(np.uint8)
        mesh.visual.vertex_colors = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], 1)
    return mesh
