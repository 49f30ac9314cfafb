"""A room-scale test video for the maps: a 4 x 4 x 3 m room (floor, four walls, ceiling) with a table, a
sofa-sized block and a coffee table, seen by a camera walking a circle inside it and looking at the walls.
Depth, labels and a shaded colour are ray-cast analytically (numpy, no renderer) and written as a native
dataset, so ``darnn-bench fuse`` reads it like any other. ``kinfu-scale`` keeps it beside the room protocol of
``scenegen render --protocol rgbd-scenes``: its depth is exact and its size fixed, so the memory rows
compare one video from run to run."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from scenegen import format as fmt
from scenegen.geometry import intrinsics_matrix, look_at
from scenegen.layouts.rgbd_scenes_v2 import CLASSES as CLASSES_V2

ROOM = (np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 3.0]))
#: RGB-D Scenes v2's ten classes (the map holds a probability for each, as a real room's would)
CLASSES = CLASSES_V2
#: (class id, min corner, max corner): furniture standing on the floor
BOXES = [(9, np.array([-0.5, -0.4, 0.0]), np.array([0.5, 0.4, 0.75])),  # a table
         (8, np.array([-1.9, 0.6, 0.0]), np.array([-1.0, 1.9, 0.8])),  # a sofa-sized block
         (5, np.array([1.2, -1.9, 0.0]), np.array([1.9, -1.2, 0.45]))]  # a coffee table


def _slab(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Rays o + t d (d (N, 3)) against the box [lo, hi]: entry and exit parameters (N,), and the axis (N,) of
    the face each enters by and of the face each leaves by."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (lo - o) / d, (hi - o) / d
    near, far = np.minimum(a, b), np.maximum(a, b)
    return near.max(1), far.min(1), near.argmax(1), far.argmin(1)


def frame(pose: np.ndarray, K: np.ndarray, width: int, height: int):
    """Depth (H, W) float32 metres (planar z), label (H, W) uint8 and colour (H, W, 3) uint8 of the room seen
    from ``pose`` (4, 4) camera to world."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    d = rays @ pose[:3, :3].T  # the parameter t along d is the camera z-depth
    o = pose[:3, 3]
    _, t, _, axis = _slab(o, d, *ROOM)  # from inside: where the rays leave the room (walls, floor, ceiling)
    label = np.zeros(len(t), dtype=np.uint8)
    for cls, lo, hi in BOXES:
        t0, t1, ax, _ = _slab(o, d, lo, hi)
        hit = (t0 <= t1) & (t0 > 0) & (t0 < t)
        t, label, axis = np.where(hit, t0, t), np.where(hit, cls, label), np.where(hit, ax, axis)
    shade = np.array([150.0, 190.0, 230.0])[axis]  # each axis's faces a grey, objects darker
    colour = np.clip(shade[:, None] * np.array([1.0, 0.95, 0.9]) * (1 - 0.15 * label[:, None]), 0, 255)
    return (t.reshape(height, width).astype(np.float32), label.reshape(height, width),
            colour.reshape(height, width, 3).astype(np.uint8))


def write_room(out: Path, frames: int = 120, width: int = 640, height: int = 480) -> Path:
    """The room video as a native dataset (one test scene, ``room``) at the Kinect v1's intrinsics: the camera
    at 1.5 m walks a circle of radius 1.2 m, a full turn, looking across the room (at a point 0.5 m up, off
    the centre to its left) at the furniture and the far walls."""
    K = intrinsics_matrix(570.3 * width / 640, 570.3 * height / 480, 320.0 * width / 640, 240.0 * height / 480)
    path = fmt.scene_dir(out, "room")
    for p in ("color", "depth", "label"):
        (path / p).mkdir(parents=True, exist_ok=True)
    records = []
    for i in range(frames):
        a = 2 * np.pi * i / frames
        eye = np.array([1.2 * np.cos(a), 1.2 * np.sin(a), 1.5])
        pose = look_at(eye, np.array([0.5 * np.cos(a + 1.2), 0.5 * np.sin(a + 1.2), 0.5]))
        depth, label, colour = frame(pose, K, width, height)
        fmt.write_png(fmt.frame_file(path, "color", i), colour)
        fmt.write_png(fmt.frame_file(path, "depth", i), fmt.encode_depth(depth))
        fmt.write_png(fmt.frame_file(path, "label", i), label)
        records.append(fmt.frame_record(i, pose, i / 30.0))
    fmt.write_json_atomic(path / fmt.SCENE_FILE, {"name": "room", "split": "test", "objects": [], "frames": records})
    fmt.write_json_atomic(out / fmt.DATASET_FILE, fmt.converted_header(
        CLASSES, K, width, height, {"test": ["room"]}, ("color", "depth", "label"),
        {"layout": "native", "generated": "benchmark.room: a 4 x 4 x 3 m room, analytic depth"}))
    return out
