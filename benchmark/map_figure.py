"""A picture of a fused semantic map: ``map.ply`` (class-coloured vertices) rendered offscreen with pyrender.

The virtual camera keeps the video's first camera's orientation and steps back along its optical axis until
the map's bounding sphere fits, so the picture needs no assumption about the world frame's up axis (renders
are Z-up, a real video's world is its first camera's frame).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from darnn.kinfu.trajectory import read_tum

FOV_Y = np.radians(50.0)
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes (x right, y down, z forward) to OpenGL's


def viewing_pose(first: np.ndarray, centre: np.ndarray, radius: float, fov_y: float = FOV_Y) -> np.ndarray:
    """(4, 4) camera-to-world (OpenCV axes) with ``first``'s rotation, looking at ``centre`` from the distance
    at which a sphere of ``radius`` fills the vertical field of view ``fov_y`` (radians), plus 10%."""
    forward = first[:3, 2] / np.linalg.norm(first[:3, 2])
    pose = np.array(first, dtype=np.float64)
    pose[:3, 3] = centre - forward * 1.1 * radius / np.sin(fov_y / 2)
    return pose


def render_map(ply: Path, trajectory: Path, png: Path, size: tuple[int, int] = (640, 480)) -> None:
    """Render the semantic mesh ``ply`` seen from the first pose of ``trajectory`` (TUM) stepped back; PNG."""
    import trimesh
    from PIL import Image

    from scenegen import gl

    gl.activate(gl.resolve("auto"))
    import pyrender

    mesh = trimesh.load(ply, process=False)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{ply} holds no triangles")
    _, poses = read_tum(trajectory)
    first = poses[np.flatnonzero(np.isfinite(poses).all(axis=(1, 2)))[0]]
    lo, hi = mesh.bounds
    pose = viewing_pose(first, (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2)
    scene = pyrender.Scene(ambient_light=np.full(3, 0.55), bg_color=np.ones(4))
    scene.add(pyrender.Mesh.from_trimesh(mesh, smooth=False))
    cam_pose = pose @ CV_TO_GL
    scene.add(pyrender.PerspectiveCamera(yfov=FOV_Y, aspectRatio=size[0] / size[1]), pose=cam_pose)
    scene.add(pyrender.DirectionalLight(intensity=2.5), pose=cam_pose)
    renderer = pyrender.OffscreenRenderer(*size)
    try:
        color, _ = renderer.render(scene)
    finally:
        renderer.delete()
    tmp = png.with_name(f".{png.name}.tmp.png")
    Image.fromarray(color).save(tmp)
    tmp.replace(png)
