"""Depth preprocessing for KinectFusion (torch, any device): bilateral filter, pyramid, vertex and normal maps.

Depth (H, W) in metres with 0 = no measurement; K (3, 3) pinhole intrinsics with pixel centres at
integer coordinates (OpenCV); vertex and normal maps are (H, W, 3) in the camera frame, zero where invalid.
"""
from __future__ import annotations


import torch
import torch.nn.functional as F

from ..compiled import Fused


def bilateral_filter(depth: torch.Tensor, radius: int = 2, sigma_space: float = 4.5,
                     sigma_depth: float = 0.03) -> torch.Tensor:
    """Edge-preserving smoothing of depth (H, W): a (2r+1)^2 window weighted by pixel distance and depth
    difference; holes stay holes and take no part in their neighbours' averages. (PCL's KinFu uses a
    radius of 6 on the GPU; 2 keeps this within the CPU budget.)"""
    return _bilateral(F.pad(depth[None, None], (radius,) * 4)[0, 0], radius, sigma_space, sigma_depth)


@Fused.on_cpu("darnn.kinfu.cpu_kernels:bilateral")
def _bilateral(padded: torch.Tensor, radius: int, sigma_space: float, sigma_depth: float) -> torch.Tensor:
    """The filter on depth zero-padded by ``radius``: compiled, the (2r+1)^2 shifted views are one loop."""
    h, w = padded.shape[0] - 2 * radius, padded.shape[1] - 2 * radius
    depth = padded[radius:radius + h, radius:radius + w]
    num = torch.zeros_like(depth)
    den = torch.zeros_like(depth)
    c = -0.5 / sigma_depth ** 2
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            nb = padded[dy:dy + h, dx:dx + w]
            # (a tensor, not math.exp: compiled, sigma_space arrives as a 0-d tensor, darnn.compiled)
            spatial = torch.as_tensor(-((dy - radius) ** 2 + (dx - radius) ** 2) / (2 * sigma_space ** 2),
                                      dtype=padded.dtype).exp()
            wgt = torch.exp((nb - depth).square() * c) * torch.where(nb > 0, spatial, 0.0)
            num = num + wgt * nb
            den = den + wgt
    return torch.where(depth > 0, num / den.clamp_min(1e-12), 0.0)


def scale_intrinsics(K: torch.Tensor, stride: int) -> torch.Tensor:
    """K (3, 3) of the image subsampled at every ``stride``-th pixel (pixels (stride i, stride j)):
    fx, fy, cx, cy divided by stride."""
    Ks = K.clone()
    Ks[:2] /= stride
    return Ks


def downsample(depth: torch.Tensor, K: torch.Tensor, max_diff: float = 0.09) -> tuple[torch.Tensor, torch.Tensor]:
    """Half resolution: pixel (i, j) averages the valid pixels of block (2i..2i+1, 2j..2j+1) within
    ``max_diff`` (3 sigma_depth) of its top-left pixel, which fixes its position, so K halves exactly
    (fx/2, cx/2). depth (H, W) -> (H//2, W//2); K (3, 3) -> (3, 3)."""
    return _block_mean(depth, max_diff), scale_intrinsics(K, 2)


@Fused.on_cpu("darnn.kinfu.cpu_kernels:block_mean")
def _block_mean(depth: torch.Tensor, max_diff: float) -> torch.Tensor:
    """``downsample``'s depth (compiled: one loop, where the eager block views and masks took 2 ms a level)."""
    h, w = depth.shape[0] // 2 * 2, depth.shape[1] // 2 * 2
    blocks = [depth[dy:h:2, dx:w:2] for dy in (0, 1) for dx in (0, 1)]  # the top-left pixel first
    ref = blocks[0]
    ok = [(b > 0) & ((b - ref).abs() < max_diff) & (ref > 0) for b in blocks]
    total = sum(torch.where(o, b, 0.0) for o, b in zip(ok, blocks))
    count = sum(o.to(depth.dtype) for o in ok)
    return total / count.clamp_min(1)


def pyramid(depth: torch.Tensor, K: torch.Tensor, levels: int = 3) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """[(depth, K)] from full resolution (level 0) down, each half the size of the one before."""
    out = [(depth, K)]
    for _ in range(levels - 1):
        out.append(downsample(*out[-1]))
    return out


def vertex_planes(depth: torch.Tensor, K: torch.Tensor) -> list[torch.Tensor]:
    """depth (H, W) -> the back-projected points' [x, y, z], each (H, W), camera frame (0 where depth is 0)."""
    h, w = depth.shape
    v, u = torch.meshgrid(torch.arange(h, device=depth.device, dtype=depth.dtype),
                          torch.arange(w, device=depth.device, dtype=depth.dtype), indexing="ij")
    return [(u - K[0, 2]) / K[0, 0] * depth, (v - K[1, 2]) / K[1, 1] * depth, depth]


def vertex_map(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """depth (H, W) -> back-projected points (H, W, 3) in the camera frame (0 where depth is 0)."""
    return torch.stack(vertex_planes(depth, K), -1)


def normal_planes(p: list[torch.Tensor]) -> tuple[list[torch.Tensor], torch.Tensor]:
    """Points [x, y, z] (each (H, W), z = 0 where missing) -> unit normals [nx, ny, nz] (each (H, W))
    from the cross product of the differences to the right and lower neighbours, oriented towards the
    camera, and where they are defined (H, W) bool; 0 where a neighbour is missing (and on the last row
    and column). Whole planes with the neighbours as zero-padded shifts: compiled, one loop."""
    right = lambda t: F.pad(t[:, 1:], (0, 1))  # noqa: E731
    down = lambda t: F.pad(t[1:, :], (0, 0, 0, 1))  # noqa: E731
    dx = [right(t) - t for t in p]
    dy = [down(t) - t for t in p]
    c = [dx[1] * dy[2] - dx[2] * dy[1], dx[2] * dy[0] - dx[0] * dy[2], dx[0] * dy[1] - dx[1] * dy[0]]
    norm = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()
    valid = p[2] > 0
    ok = valid & right(valid) & down(valid) & (norm > 1e-12)  # the padding fails the last row and column
    facing = c[0] * p[0] + c[1] * p[1] + c[2] * p[2] > 0
    scale = torch.where(ok, torch.where(facing, -1.0, 1.0) / norm.clamp_min(1e-12), 0.0)
    return [ci * scale for ci in c], ok


def normal_map(vertices: torch.Tensor) -> torch.Tensor:
    """(H, W, 3) points -> unit normals (H, W, 3): ``normal_planes`` of its planes."""
    return torch.stack(normal_planes(list(vertices.unbind(-1)))[0], -1)


def depth_range(depth: torch.Tensor, near: float = 0.25, far: float = 6.0) -> torch.Tensor:
    """Depth with measurements outside [near, far] removed (the protocol's 0.25-6 m)."""
    return torch.where((depth >= near) & (depth <= far), depth, torch.zeros_like(depth))
