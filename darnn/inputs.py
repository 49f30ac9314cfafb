"""Network inputs from a frame: colour, depth, normals, RGB-D (numpy in, float32 torch out).

Every modality becomes a 0-255 image with 3 channels, minus PIXEL_MEANS, as (3, H, W) (RGB-D: (6, H, W),
colour then depth). Depth holes give no NaNs: they stay 0 before the mean is taken off.
"""
from __future__ import annotations

import numpy as np
import torch

from scenegen.geometry import backproject

#: Per-channel means subtracted from every 0-255 input (the RGB order of the released code's BGR means).
PIXEL_MEANS = np.array([122.7717, 115.9465, 102.9801], dtype=np.float32)
MODALITIES = ("rgb", "depth", "normal", "rgbd")


def _to_tensor(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray((image.astype(np.float32) - PIXEL_MEANS).transpose(2, 0, 1)))


def depth_image(depth: np.ndarray) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) float32 in 0-255: depth / the frame's max depth x 255, tiled."""
    d = np.nan_to_num(depth.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    top = float(d.max())
    scaled = d / top * 255.0 if top > 0 else np.zeros_like(d)
    return np.repeat(scaled[..., None], 3, axis=2)


def normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit normals in the camera frame (facing the camera) from the cross product of the
    back-projected neighbours' differences; (0, 0, 0) where a neighbour has no depth or at the border."""
    p = backproject(depth, K)
    valid = depth > 0
    n = np.zeros_like(p)
    dx = p[1:-1, 2:] - p[1:-1, :-2]
    dy = p[2:, 1:-1] - p[:-2, 1:-1]
    c = np.cross(dx, dy)
    ok = valid[1:-1, 1:-1] & valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1]
    norm = np.linalg.norm(c, axis=-1, keepdims=True)
    ok &= norm[..., 0] > 1e-12
    c = np.where(ok[..., None], c / np.where(norm > 1e-12, norm, 1.0), 0.0)
    c = np.where((c[..., 2:3] > 0) & ok[..., None], -c, c)  # face the camera (which looks along +z)
    n[1:-1, 1:-1] = c
    return n


def normal_image(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 in 0-255: 127.5 n + 127.5 (holes map to 127.5)."""
    return (normals(depth, K) * 127.5 + 127.5).astype(np.float32)


def make_input(modality: str, color: np.ndarray, depth: np.ndarray, K: np.ndarray) -> torch.Tensor:
    """(3, H, W) for rgb, depth, normal; (6, H, W) for rgbd (colour first)."""
    if modality == "rgb":
        return _to_tensor(color)
    if modality == "depth":
        return _to_tensor(depth_image(depth))
    if modality == "normal":
        return _to_tensor(normal_image(depth, K))
    if modality == "rgbd":
        return torch.cat([_to_tensor(color), _to_tensor(depth_image(depth))])
    raise ValueError(f"unknown input {modality!r}; expected one of {', '.join(MODALITIES)}")


def streams(modality: str) -> int:
    return 2 if modality == "rgbd" else 1
