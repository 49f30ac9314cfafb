"""Evaluating and exporting the semantic map: 3D point precision and recall, 2D labels, the labelled mesh."""
from __future__ import annotations

import numpy as np
import torch
import trimesh

from typing import Iterable

from scenegen.layouts.cloud import CloudCells, depth_tolerance



def _project(points: np.ndarray, depth: np.ndarray, pose: np.ndarray, K: np.ndarray, tolerance: float | None,
             cells: CloudCells | None = None):
    """Where world points (P, 3) fall in a frame (pose (4, 4) camera to world, depth (H, W) metres): the
    indices (M,) of the points visible there (in front, inside the image, and the frame's depth within
    ``tolerance`` of the point's; None: ``scenegen.layouts.cloud.depth_tolerance``), ascending, and their
    flat pixel indices (M,). ``cells``: the points' CloudCells, to project only the cubes in view."""
    idx = cells.in_view(pose, K, *depth.shape, margin=1.0) if cells is not None else np.arange(len(points))
    cam = (points[idx] - pose[:3, 3]) @ pose[:3, :3]
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(cam[:, 0] / z * K[0, 0] + K[0, 2])
        v = np.round(cam[:, 1] / z * K[1, 1] + K[1, 2])
    h, w = depth.shape
    inside = np.flatnonzero((z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h))
    pix = v[inside].astype(np.int64) * w + u[inside].astype(np.int64)
    d, z = depth.reshape(-1)[pix], z[inside]
    tol = depth_tolerance(d) if tolerance is None else tolerance
    ok = (d > 0) & (np.abs(d - z) < tol)
    return idx[inside[ok]], pix[ok]


def _cells(points: np.ndarray) -> CloudCells | None:
    # a room's reference cloud (millions of points) is mostly outside any one frame; a few points are not worth it
    return CloudCells(points) if len(points) > 50_000 else None


class Projections:
    """Each frame's visible points and their pixels (``_project``) for one set of points seen by one video,
    made on first use and kept (int32: a room's 300,000 points a frame, 120 frames, about 290 MB): Table
    4's maps of one video (dataset and KinectFusion poses, the ablations) see the same points from the
    same dataset frames, and projecting a room's cloud took about half a second a frame.
    points (P, 3); depths [(H, W)] metres; poses (N, 4, 4) camera to world (the dataset's)."""

    def __init__(self, points: np.ndarray, depths: list[np.ndarray], poses: np.ndarray, K: np.ndarray,
                 tolerance: float | None):
        self.points, self.depths, self.poses, self.K, self.tolerance = points, depths, poses, K, tolerance
        self._frames: list[tuple[np.ndarray, np.ndarray]] | None = None

    def matches(self, points: np.ndarray, depths: list[np.ndarray], poses: np.ndarray, K: np.ndarray,
                tolerance: float | None) -> bool:
        """Whether these are the inputs it was made for (the same arrays, or equal ones)."""
        same = lambda a, b: a is b or (a.shape == b.shape and np.array_equal(a, b))  # noqa: E731
        return (tolerance == self.tolerance and same(points, self.points) and same(poses, self.poses)
                and same(np.asarray(K), np.asarray(self.K)) and len(depths) == len(self.depths)
                and all(same(a, b) for a, b in zip(depths, self.depths)))

    def __iter__(self):
        if self._frames is None:
            cells = _cells(self.points)
            self._frames = []
            for depth, pose in zip(self.depths, self.poses):
                idx, pix = _project(self.points, depth, pose, self.K, self.tolerance, cells)
                self._frames.append((idx.astype(np.int32), pix.astype(np.int32)))
        return iter(self._frames)


def visible(points: np.ndarray, depths: list[np.ndarray], poses: np.ndarray, K: np.ndarray,
            tolerance: float | None = 0.005, projections: Projections | None = None) -> np.ndarray:
    """(P,) bool: the point projects into some frame where the frame's depth is within ``tolerance``
    of the point's (the paper's visibility test). depths: [(H, W)] metres; poses (N, 4, 4) camera to world.
    ``projections``: those of these inputs, made earlier (``Projections``)."""
    seen = np.zeros(len(points), dtype=bool)
    for idx, _ in projections if projections is not None else _OneUse(points, depths, poses, K, tolerance):
        seen[idx] = True
    return seen


def vote_point_labels(points: np.ndarray, depths: list[np.ndarray], poses: np.ndarray, K: np.ndarray,
                      frame_labels: Iterable[np.ndarray], num_classes: int,
                      tolerance: float | None = None,
                      projections: Projections | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The paper's 3D point labels (Table 4): each point (P, 3) projected into every frame with the
    dataset's poses (N, 4, 4), visible where ``_project`` says so, votes there for the map's label of its
    pixel in ``frame_labels`` [(H, W) ints, -1 none: the map rendered into the frame with the map's own
    poses; read one at a time, a generator will do]; its label is the most frequent vote. Returns visible
    (P,) bool and labels (P,) int64, -1 for a point never visible or with no vote. ``projections``:
    those of these inputs, made earlier (``Projections``)."""
    votes = np.zeros(len(points) * num_classes, dtype=np.int32)  # (P, C) flat: np.add.at's fast 1-D path
    seen = np.zeros(len(points), dtype=bool)
    if projections is None:
        projections = _OneUse(points, depths, poses, K, tolerance)
    for (idx, pix), labels in zip(projections, frame_labels):
        seen[idx] = True
        lab = labels.reshape(-1)[pix]
        vote = (lab >= 0) & (lab < num_classes)
        np.add.at(votes, idx[vote].astype(np.int64) * num_classes + lab[vote], 1)
    votes = votes.reshape(len(points), num_classes)
    out = np.where(votes.sum(1) > 0, votes.argmax(1), -1)
    return seen, out


class _OneUse(Projections):
    """Projections made frame by frame and not kept (a call without a cache holds one frame's at a time)."""

    def __iter__(self):
        cells = _cells(self.points)
        return (_project(self.points, d, p, self.K, self.tolerance, cells) for d, p in zip(self.depths, self.poses))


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


def point_labels(volume, points: np.ndarray, chunk: int = 200_000) -> np.ndarray:
    """Map labels (P,) of world points, -1 where the map has none."""
    out = []
    for i in range(0, len(points), chunk):
        p = torch.as_tensor(points[i:i + chunk], dtype=torch.float32, device=volume.device)
        out.append(volume.labels_at(p).cpu().numpy())
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def semantic_mesh(volume, colours: np.ndarray | None = None) -> trimesh.Trimesh:
    """Marching cubes of the TSDF's zero level over observed voxels, in world metres (a dense volume in one
    piece, a sparse one chunk by chunk, the seams' vertices merged); vertices coloured by their map class
    (colours: (C, 3) uint8, grey where unlabelled) when the map has labels."""
    from skimage.measure import marching_cubes

    parts = []
    for first, tsdf_t, weight_t in volume.surface_chunks():
        tsdf = tsdf_t.cpu().numpy()
        observed = weight_t.cpu().numpy() > 0
        if not (observed.any() and tsdf[observed].min() < 0 < tsdf[observed].max()):
            continue
        try:
            verts, faces, _, _ = marching_cubes(tsdf, level=0.0, mask=observed)
        except RuntimeError:  # the sign changes only next to unobserved voxels: no whole cube holds a surface
            continue
        world = first.cpu().numpy() + volume.cfg.voxel_size * verts[:, ::-1]  # (z, y, x) -> x, y, z
        # skimage orders faces for increasing values outward; the TSDF grows towards free space, so flip
        parts.append(trimesh.Trimesh(world, faces[:, ::-1], process=False))
    if not parts:
        return trimesh.Trimesh()
    mesh = parts[0] if len(parts) == 1 else trimesh.util.concatenate(parts)
    if len(parts) > 1:
        mesh.merge_vertices()
    if volume.probs is not None and colours is not None:
        lab = point_labels(volume, np.asarray(mesh.vertices))  # every piece's (a sparse map's several)
        rgb = np.where(lab[:, None] >= 0, colours[np.clip(lab, 0, None)], 128).astype(np.uint8)
        mesh.visual.vertex_colors = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], 1)
    return mesh
