"""Pure numpy camera geometry. Conventions used everywhere in the toolkit:

* Camera poses are camera-to-world 4x4 matrices in OpenCV axes
  (x right, y down, z forward); the world is Z-up, metres.
* Pixel (u, v) = (column, row) has its centre at integer coordinates, so
  ``u = fx * X / Z + cx`` hits the centre of column ``round(u)``.
* Depth is planar: the camera-frame Z of the surface, metres; 0 means no surface.
"""
from __future__ import annotations

import numpy as np

#: Flips OpenCV camera axes (x right, y down, z forward) to OpenGL ones
#: (x right, y up, z backward); it is its own inverse.
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """K: (3, 3) float64 pinhole matrix."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def rotation_z(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +Z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(4, 4) rigid transform from rotation (3, 3) and translation (3,)."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0), roll: float = 0.0) -> np.ndarray:
    """Camera-to-world pose (4, 4), OpenCV axes, at ``eye`` looking at ``target``.

    eye, target: (3,) world points, metres. roll: radians about the viewing axis,
    positive turning the image content clockwise. The camera's x axis is level
    (perpendicular to ``up``) when roll is 0.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x /= norm
    y = np.cross(z, x)
    rot = np.stack([x, y, z], axis=1)
    c, s = np.cos(roll), np.sin(roll)
    roll_mat = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return make_pose(rot @ roll_mat, eye)


def spherical_to_cartesian(distance: float, azimuth: float, elevation: float) -> np.ndarray:
    """(3,) offset at ``distance`` with azimuth (from +X towards +Y) and elevation (above the XY plane), radians."""
    ce = np.cos(elevation)
    return distance * np.array([ce * np.cos(azimuth), ce * np.sin(azimuth), np.sin(elevation)])


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply pose (4, 4) to points (..., 3); returns (..., 3)."""
    return points @ pose[:3, :3].T + pose[:3, 3]


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform."""
    inv = np.eye(4)
    inv[:3, :3] = pose[:3, :3].T
    inv[:3, 3] = -pose[:3, :3].T @ pose[:3, 3]
    return inv


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points of a depth image.

    depth: (H, W) float, metres (planar z); K: (3, 3).
    Returns (H, W, 3) float64; pixels with depth 0 give the origin.
    """
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = depth.astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=-1)


def project(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points (..., 3) with K (3, 3).

    Returns uv (..., 2) in pixels and z (...,) in metres (uv is undefined where z <= 0).
    """
    z = points[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * points[..., 0] / z + K[0, 2]
        v = K[1, 1] * points[..., 1] / z + K[1, 2]
    return np.stack([u, v], axis=-1), z


def depth_to_world(depth: np.ndarray, K: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """World points (N, 3) of the pixels of ``depth`` (H, W) with depth > 0, in row-major order."""
    pts = backproject(depth, K)[depth > 0]
    return transform_points(cam_to_world, pts)
