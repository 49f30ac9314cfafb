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

import numpy as np
import torch

from .compiled import cpu_kernels_enabled
from .device import match_numba_threads


@dataclass
class Association:
    u0: torch.Tensor  # (B, N) long: column of the rounded projection of each pixel of frame t+1 in frame t,
    #                  clamped to [-r, W + r - 1] (beyond that no window reaches the image)
    v0: torch.Tensor  # (B, N) long: its row, clamped to [-r, H + r - 1]
    valid: torch.Tensor  # (B, N, K) bool: window offset k of pixel n accepted
    offsets: list[tuple[int, int]]  # (dy, dx) per k
    height: int
    width: int

    @property
    def count(self) -> torch.Tensor:
        """(B, N) accepted neighbours per pixel."""
        return self.valid.sum(dim=2)

    def indices(self) -> torch.Tensor:
        """(B, N, K) flat indices in frame t of every window offset (clamped to the image)."""
        dy, dx = _offset_tensors(self.offsets, self.u0.device)
        vv = (self.v0[..., None] + dy).clamp(0, self.height - 1)
        uu = (self.u0[..., None] + dx).clamp(0, self.width - 1)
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
    offsets = [(dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)]
    # float32 on the CPU: association_kernels (DARNN_CPU_KERNELS=0: the device-neutral torch path, as CUDA runs)
    if cpu_kernels_enabled() and dev.type == "cpu" and dt == depth_prev.dtype == torch.float32:
        return _associate_kernel(depth_cur, depth_prev, K, T, radius, max_depth_diff, offsets)
    v, u = torch.meshgrid(torch.arange(h, device=dev, dtype=dt), torch.arange(w, device=dev, dtype=dt),
                          indexing="ij")
    z = depth_cur.reshape(b, -1)
    fx, fy, cx, cy = K[:, 0, 0, None], K[:, 1, 1, None], K[:, 0, 2, None], K[:, 1, 2, None]
    px, py = (u.reshape(1, -1) - cx) / fx * z, (v.reshape(1, -1) - cy) / fy * z
    # R p + t spelled out, each row's terms summed left to right (a matmul's order and fused multiply-adds
    # are the library's): what the CPU kernel computes, op for op
    mx, my, zm = (T[:, i, 0, None] * px + T[:, i, 1, None] * py + T[:, i, 2, None] * z + T[:, i, 3, None]
                  for i in range(3))
    # A moved point within max_depth_diff of the camera could only match a hole; requiring zm >=
    # max_depth_diff lets the depth test alone reject holes (d = 0) below.
    ok = (z > 0) & (zm >= max_depth_diff)
    safe = torch.where(ok, zm, torch.ones_like(zm))
    r = radius
    # Projections more than r pixels outside the image have no neighbour in it (and are clamped to
    # r outside); the rest look up their window in frame t's depth padded by 2r zeros, so no window
    # needs clamping, and the zero padding fails the depth test.
    u0 = torch.round(fx * mx / safe + cx).clamp(-r - 1, w + r).long()
    v0 = torch.round(fy * my / safe + cy).clamp(-r - 1, h + r).long()
    ok &= (u0 >= -r) & (u0 < w + r) & (v0 >= -r) & (v0 < h + r)
    u0.clamp_(-r, w + r - 1)
    v0.clamp_(-r, h + r - 1)
    wp, side = w + 4 * r, 2 * r + 1
    padded = torch.nn.functional.pad(depth_prev, (2 * r, 2 * r, 2 * r, 2 * r)).reshape(b, -1)
    top_left = (v0 + r) * wp + u0 + r  # (B, N)
    valid = _window_test(padded, top_left, zm, ok, wp, side, max_depth_diff)
    return Association(u0, v0, valid, offsets, h, w)


def _window_test(padded, top_left, zm, ok, wp: int, side: int, max_diff: float) -> torch.Tensor:
    """(B, N, side^2) bool: the window test on any device. padded (B, P) depth, flat rows of wp;
    top_left (B, N) each window's top-left flat index; zm (B, N) the moved points' depth; ok (B, N)."""
    b, total = padded.shape
    # Every window as an overlapping (side, side) view at its top-left flat index, picked with one
    # index per pixel (not one per window entry): half the cost of a gather.
    windows = padded.as_strided((b, total - (side - 1) * (wp + 1), side, side), (total, 1, wp, 1))
    d = windows[torch.arange(b, device=padded.device)[:, None], top_left].view(b, -1, side * side)
    return ((d - zm[..., None]).abs_() < max_diff) & ok[..., None]


def _associate_kernel(depth_cur, depth_prev, K, T, radius: int, max_diff: float, offsets) -> Association:
    """``associate`` on the CPU in float32 by ``association_kernels.associate_frame``: the same u0, v0 and
    accepted neighbours, one pass a frame pair (a 160x128 pair: 2.2 ms of torch ops -> 0.5 ms)."""
    from .association_kernels import associate_frame

    match_numba_threads()
    b, h, w = depth_cur.shape
    u0, v0 = (torch.empty(b, h * w, dtype=torch.int64) for _ in range(2))
    valid = torch.zeros(b, h * w, (2 * radius + 1) ** 2, dtype=torch.bool)
    f = np.float32
    for i in range(b):
        k = K[i]
        associate_frame(depth_cur[i].contiguous().numpy(), depth_prev[i].contiguous().numpy(), f(k[0, 0]), f(k[1, 1]),
                        f(k[0, 2]), f(k[1, 2]), T[i].contiguous().numpy(), radius, f(max_diff), u0[i].numpy(),
                        v0[i].numpy(), valid[i].numpy())
    return Association(u0, v0, valid, offsets, h, w)


def _csr(crow: torch.Tensor, col: torch.Tensor, val: torch.Tensor, n: int) -> torch.Tensor:
    with warnings.catch_warnings():  # "sparse CSR support is in beta"
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, col, val, (n, n))


def averaging_matrices(assoc: Association, dtype: torch.dtype) -> list[_Averaging]:
    """Per batch item, the CSR (N, N) matrix whose row n averages the accepted neighbours of pixel n
    (int32 indices: less memory traffic than int64 in every pass over its ~25 entries a pixel)."""
    n = assoc.height * assoc.width
    dy, dx = _offset_tensors(assoc.offsets, assoc.u0.device)
    step = (dy * assoc.width + dx).int()  # accepted neighbours lie inside the image, so flat offsets add up
    centre = (assoc.v0 * assoc.width + assoc.u0).int()
    count = assoc.count
    inv = 1.0 / count.to(dtype).clamp_min(1)
    mats = []
    for b in range(count.shape[0]):
        entry = assoc.valid[b].view(-1).nonzero().squeeze(1)  # n * K + k, ascending: sorted by row
        col = torch.add(centre[b, :, None], step).view(-1).index_select(0, entry)
        crow = torch.cat([count.new_zeros(1), count[b].cumsum(0)]).int()
        mats.append(_Averaging(_csr(crow, col, inv[b].repeat_interleave(count[b]), n), count[b]))
    return mats


class _Averaging:
    """One batch item's averaging matrix and, built on first use (training only), its transpose."""

    def __init__(self, m: torch.Tensor, count: torch.Tensor):
        self.m, self.count, self._t = m, count, None

    def transposed(self) -> torch.Tensor:
        """CSR of M^T by a stable int32 sort of the entries by column: the columns arrive nearly sorted
        (neighbouring pixels' windows overlap), which a stable sort exploits (~1.5x faster here than an
        unstable one and than int64 keys); it is still the transpose's main cost."""
        if self._t is None:
            m, n = self.m, self.m.shape[0]
            col = m.col_indices()
            order = torch.sort(col, stable=True).indices
            rows = torch.arange(n, dtype=torch.int32, device=col.device).repeat_interleave(self.count)
            crow = torch.cat([col.new_zeros(1, dtype=torch.long), torch.bincount(col, minlength=n).cumsum(0)])
            self._t = _csr(crow.int(), rows.index_select(0, order), m.values().index_select(0, order), n)
        return self._t


class _Carry(torch.autograd.Function):
    """y_b = M_b s_b for pixel-major states s (B, N, C), with the backward M_b^T g_b built explicitly (and
    once for all the states carried by one matrix): autograd's own backward of a CSR product is several
    times slower than the forward on the CPU. Products go straight into the output (addmm, beta 0):
    ``M @ s`` would zero-fill a result and copy it over, two extra passes over an (N, C) state."""

    @staticmethod
    def forward(ctx, s, ops):
        ctx.ops = ops
        return _products([op.m for op in ops], s)

    @staticmethod
    def backward(ctx, g):
        return _products([op.transposed() for op in ctx.ops], g), None


def _products(mats: list[torch.Tensor], s: torch.Tensor) -> torch.Tensor:
    """(B, N, C) -> (B, N, C): mats[b] @ s[b]."""
    s = s.contiguous()
    out = torch.empty_like(s)
    for b, m in enumerate(mats):
        torch.addmm(out[b], m, s[b], beta=0, out=out[b])
    return out


def carry(assoc: Association, h: torch.Tensor, w: torch.Tensor, max_weight: float = 50.0):
    """Move states (B, C, H, W) of frame t to frame t+1: the mean over accepted neighbours, w clipped at
    ``max_weight``; zeros where none is accepted. Differentiable with respect to h and w.

    One sparse (CSR) matrix product per state and batch item on pixel-major (N, C) views, at most 49
    entries a row: several times faster than 49 gathers on the CPU, forward and backward. The views
    are free for channels-last states, and the results are channels-last. Without autograd on the CPU
    (evaluation, ``fuse``) a kernel walks each pixel's accepted neighbours instead, building no matrix:
    the same numbers, about half the time (``association_kernels``; ``DARNN_CPU_KERNELS=0``: the products).
    """
    if cpu_kernels_enabled() and h.device.type == "cpu" and h.dtype == w.dtype == torch.float32 and not (
            torch.is_grad_enabled() and (h.requires_grad or w.requires_grad)):
        return _carry_kernel(assoc, h, w, max_weight)
    return _carry_products(assoc, h, w, max_weight)


def _carry_products(assoc: Association, h: torch.Tensor, w: torch.Tensor, max_weight: float):
    """``carry`` by CSR products, differentiable, on any device."""
    b, c, height, width = h.shape
    ops = averaging_matrices(assoc, h.dtype)

    def move(s: torch.Tensor) -> torch.Tensor:
        flat = s.permute(0, 2, 3, 1).reshape(b, height * width, c)
        return _Carry.apply(flat, ops).view(b, height, width, c).permute(0, 3, 1, 2)

    return move(h), move(w.clamp(max=max_weight))


def _carry_kernel(assoc: Association, h: torch.Tensor, w: torch.Tensor, max_weight: float):
    """``carry`` without autograd on the CPU: one pass over each pixel's accepted neighbours for both
    states (``association_kernels.carry_mean_parallel``, on torch's number of threads; no matrices), the
    same numbers as the CSR products."""
    from .association_kernels import carry_mean_parallel

    match_numba_threads()
    b, c, height, width = h.shape
    pixel_major = lambda s: s.permute(0, 2, 3, 1).reshape(b, height * width, c).contiguous()  # noqa: E731
    sh, sw = pixel_major(h), pixel_major(w)
    oh, ow = torch.empty_like(sh), torch.empty_like(sw)
    dy, dx = (t.numpy() for t in _offset_tensors(assoc.offsets, "cpu"))
    for i in range(b):
        carry_mean_parallel(assoc.valid[i].numpy(), assoc.u0[i].numpy(), assoc.v0[i].numpy(), width, dy, dx,
                            sh[i].numpy(), sw[i].numpy(), np.float32(max_weight), oh[i].numpy(), ow[i].numpy())
    back = lambda s: s.view(b, height, width, c).permute(0, 3, 1, 2)  # noqa: E731  channels-last, as the products'
    return back(oh), back(ow)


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
    same = prev.gather(1, idx.reshape(b, -1)).reshape(idx.shape) == cur[..., None]
    pairs = int(assoc.valid.sum())
    match = int((assoc.valid & same).sum())
    return {"associated_fraction": float(associated.sum()) / max(int(has_depth.sum()), 1),
            "instance_agreement": match / max(pairs, 1)}
