"""Data association between consecutive frames for the DA-RNN's recurrent states (torch, any device).

For each pixel of frame t+1 with depth: back-project with K, move into frame t with the relative pose,
project, and look in the 7x7 window (radius 3) around the projection; a neighbour is accepted when its
depth in frame t differs from the moved point's depth by less than 0.02 m (the occlusion test). The
carried state of the pixel is the mean (h, w) of its accepted neighbours, with w clipped at 50; a
pixel with no accepted neighbour gets zeros (the paper's rule).

Poses are camera-to-world (4, 4), OpenCV axes; depth (B, H, W) in metres, 0 = none.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch


@dataclass
class Association:
    u0: torch.Tensor  # (B, N) long: column of the rounded projection of each pixel of frame t+1 in frame t
    v0: torch.Tensor  # (B, N) long: its row
    valid: torch.Tensor  # (B, K, N) bool: window offset k accepted
    offsets: list[tuple[int, int]]  # (dy, dx) per k
    height: int
    width: int

    @property
    def count(self) -> torch.Tensor:
        """(B, N) accepted neighbours per pixel."""
        return self.valid.sum(dim=1)

    def indices(self) -> torch.Tensor:
        """(B, K, N) flat indices in frame t of every window offset (clamped to the image)."""
        dy, dx = _offset_tensors(self.offsets, self.u0.device)
        vv = (self.v0[:, None] + dy[None, :, None]).clamp(0, self.height - 1)
        uu = (self.u0[:, None] + dx[None, :, None]).clamp(0, self.width - 1)
        return vv * self.width + uu


def _offset_tensors(offsets: list[tuple[int, int]], device) -> tuple[torch.Tensor, torch.Tensor]:
    o = torch.tensor(offsets, dtype=torch.long, device=device)
    return o[:, 0], o[:, 1]


def relative_pose(prev_pose: torch.Tensor, cur_pose: torch.Tensor) -> torch.Tensor:
    """Frame-t-from-frame-(t+1) transform (..., 4, 4) from camera-to-world poses of frames t and t+1."""
    return torch.linalg.inv(prev_pose) @ cur_pose


def associate(depth_cur: torch.Tensor, depth_prev: torch.Tensor, K: torch.Tensor, prev_from_cur: torch.Tensor,
              radius: int = 3, max_depth_diff: float = 0.02) -> Association:
    """Associate frame t+1 (``depth_cur``) with frame t (``depth_prev``).

    depth_cur, depth_prev: (B, H, W) metres; K: (3, 3) or (B, 3, 3); prev_from_cur: (4, 4) or (B, 4, 4).
    """
    b, h, w = depth_cur.shape
    dev, dt = depth_cur.device, depth_cur.dtype
    K = K.to(dev, dt).expand(b, 3, 3)
    T = prev_from_cur.to(dev, dt).expand(b, 4, 4)
    v, u = torch.meshgrid(torch.arange(h, device=dev, dtype=dt), torch.arange(w, device=dev, dtype=dt),
                          indexing="ij")
    z = depth_cur.reshape(b, -1)
    fx, fy, cx, cy = K[:, 0, 0, None], K[:, 1, 1, None], K[:, 0, 2, None], K[:, 1, 2, None]
    pts = torch.stack([(u.reshape(1, -1) - cx) / fx * z, (v.reshape(1, -1) - cy) / fy * z, z], dim=-1)  # (B, N, 3)
    moved = pts @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
    zm = moved[..., 2]
    ok = (z > 0) & (zm > 1e-6)
    safe = torch.where(ok, zm, torch.ones_like(zm))
    u0 = torch.round(fx * moved[..., 0] / safe + cx).long()
    v0 = torch.round(fy * moved[..., 1] / safe + cy).long()
    offsets = [(dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)]
    dy, dx = _offset_tensors(offsets, dev)
    uu, vv = u0[:, None] + dx[None, :, None], v0[:, None] + dy[None, :, None]  # (B, K, N)
    inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
    idx = vv.clamp(0, h - 1) * w + uu.clamp(0, w - 1)
    d = depth_prev.reshape(b, -1).gather(1, idx.reshape(b, -1)).reshape(idx.shape)
    valid = ok[:, None] & inside & (d > 0) & ((d - zm[:, None]).abs() < max_depth_diff)
    return Association(u0, v0, valid, offsets, h, w)


def averaging_matrices(assoc: Association, dtype: torch.dtype) -> list[torch.Tensor]:
    """Per batch item, the sparse CSR (N, N) matrix whose row n averages the accepted neighbours of pixel n."""
    n = assoc.height * assoc.width
    idx = assoc.indices().transpose(1, 2)  # (B, N, K)
    valid = assoc.valid.transpose(1, 2)  # (B, N, K): row-major selection keeps entries sorted by row
    count = assoc.count
    inv = 1.0 / count.to(dtype).clamp_min(1)
    mats = []
    for b in range(idx.shape[0]):
        keep = valid[b]
        crow = torch.cat([count.new_zeros(1), count[b].cumsum(0)])
        with warnings.catch_warnings():  # "sparse CSR support is in beta"
            warnings.simplefilter("ignore", UserWarning)
            mats.append(torch.sparse_csr_tensor(crow, idx[b][keep], inv[b][:, None].expand(n, keep.shape[1])[keep],
                                                (n, n)))
    return mats


def carry(assoc: Association, h: torch.Tensor, w: torch.Tensor, max_weight: float = 50.0):
    """Move states (B, C, H, W) of frame t to frame t+1: the mean over accepted neighbours, w clipped at
    ``max_weight``; zeros where none is accepted. Differentiable with respect to h and w.

    One sparse (CSR) matrix product per batch item, at most 49 entries a row: several times faster than
    49 gathers on the CPU, forward and backward.
    """
    b, c = h.shape[:2]
    mats = averaging_matrices(assoc, h.dtype)
    both = torch.cat([h, w.clamp(max=max_weight)], dim=1).reshape(b, 2 * c, -1)
    out = torch.stack([(mats[i] @ both[i].T).T for i in range(b)])
    return out[:, :c].reshape_as(h), out[:, c:].reshape_as(w)


def association_quality(assoc: Association, depth_cur: torch.Tensor, inst_cur: torch.Tensor,
                        inst_prev: torch.Tensor) -> dict[str, float]:
    """Against the instance pass: the fraction of pixels with depth that got an association, and the
    fraction of accepted (pixel, neighbour) pairs whose instance ids match."""
    b = depth_cur.shape[0]
    has_depth = depth_cur.reshape(b, -1) > 0
    associated = (assoc.count > 0) & has_depth
    cur = inst_cur.reshape(b, -1)
    prev = inst_prev.reshape(b, -1)
    idx = assoc.indices()
    same = prev.gather(1, idx.reshape(b, -1)).reshape(idx.shape) == cur[:, None]
    pairs = int(assoc.valid.sum())
    match = int((assoc.valid & same).sum())
    return {"associated_fraction": float(associated.sum()) / max(int(has_depth.sum()), 1),
            "instance_agreement": match / max(pairs, 1)}
