"""A dense TSDF voxel grid with per-voxel class probabilities (torch, CPU or CUDA).

The grid covers a box: voxel (i, j, k) of the (nz, ny, nx) arrays has its centre at
``origin + voxel_size * (k, j, i)`` (x, y, z, metres, world frame). TSDF values are distances to the
surface divided by the truncation, in [-1, 1]; unobserved voxels hold 1 with weight 0.
Poses are camera-to-world (4, 4), OpenCV axes.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..compiled import Fused
from .preprocess import scale_intrinsics, vertex_map

BLOCK = 8  # voxels per block side: integration touches only the blocks near the measured surface
VOLUME_KINDS = ("dense", "sparse")
LABEL_FUSION = ("average", "bayes")
_MIN_LIKELIHOOD = 1e-4  # a class the network gives ~0 is not ruled out for good by one frame (Bayesian rule)


def pixel_major(probs: torch.Tensor, device: torch.device) -> torch.Tensor:
    """Class probabilities (C, H, W) as (H W, C) float32 rows on ``device``: a view where their memory is
    already pixel-major (channels-last, as ``torch.permute`` of an (H, W, C) tensor gives), else a copy
    (on the CPU by ``sparse_kernels.pixel_rows``: torch's permute-and-copy of an (8, 19200) frame took
    0.3 ms, the kernel about a fifth)."""
    probs = probs.to(device, torch.float32)
    if probs.device.type == "cpu" and probs.dim() == 3 and probs.is_contiguous():
        from .sparse_kernels import pixel_rows

        out = torch.empty(probs.shape[1] * probs.shape[2], probs.shape[0])
        pixel_rows(probs.detach().reshape(probs.shape[0], -1).numpy(), out.numpy())
        return out
    return probs.permute(1, 2, 0).reshape(-1, probs.shape[0]).contiguous()


def observation_rows(labels: torch.Tensor, device: torch.device) -> torch.Tensor:
    """What a frame's labels give ``fuse_labels``: class probabilities (C, H, W) as (H W, C) float32 rows
    (``pixel_major``), or class ids (H, W) (an integer tensor: hard labels, as ground truth) as (H W,) int64."""
    if labels.dtype.is_floating_point:
        return pixel_major(labels, device)
    return labels.to(device, torch.int64).reshape(-1)


def fuse_labels(probs: torch.Tensor, weight: torch.Tensor, idx: torch.Tensor, obs: torch.Tensor, rule: str,
                cap: float, pix: torch.Tensor | None = None) -> None:
    """Update voxels ``idx`` (L,) of the class probabilities ``probs`` (N, C) and their weights (N,) in place
    with observed probabilities ``obs`` (L, C), or with those of an image ``obs`` (H W, C) at pixels ``pix``
    (L,) (all zeros: no label at that pixel). ``obs`` may also hold class ids, (L,) or (H W,) int64: their
    one-hot rows, made in the update's loop (an id outside [0, C): no label).

    average (the paper's): the running mean, weight capped at ``cap``. bayes (SemanticFusion, Kimera): the
    voxel's distribution times the observation, renormalised, computed in log space, with observations
    floored at 1e-4; a voxel seen for the first time starts uniform. Both keep probabilities (summing to 1
    where labelled, 0 where never), so sampling and argmax read them alike; the weight counts observations.
    A voxel's C values contiguous (rows of ``probs`` and ``obs``) make each gather one short read: with
    class-major (C, N) storage the same update took 5x as long (9.4 ms against 1.8 on 237,000 voxels of a
    640x480 frame, 8 classes)."""
    if pix is None:
        pix = torch.arange(obs.shape[0], device=obs.device)
    _fuse_labels_(probs, weight, idx, obs, pix, rule, cap, probs.shape[1])


@Fused
def _fuse_labels_(probs: torch.Tensor, weight: torch.Tensor, idx: torch.Tensor, image: torch.Tensor,
                  pix: torch.Tensor, rule: str, cap: float, classes: int) -> None:
    """``fuse_labels`` in place: the gathers, the update and the writes in one loop (a separate index_copy_
    of the new rows took a third of the update's time). ``classes`` (C) is a constant of the kernel: with C
    a symbol every element's row and class took an integer division (1.5x the time, 7 classes)."""
    probs = probs.view(-1, classes)
    if image.dtype.is_floating_point:
        image = image.view(-1, classes)
    new, new_w = _label_update(probs, weight, idx, image, pix, rule, cap)
    probs.index_put_((idx,), new)
    weight.index_put_((idx,), new_w)


def _label_update(probs: torch.Tensor, weight: torch.Tensor, idx: torch.Tensor, image: torch.Tensor,
                  pix: torch.Tensor, rule: str, cap: float):
    """``fuse_labels``'s new probabilities (L, C) and weights (L,) (eager, ten passes over the (L, C) values
    took 16 ms of a 640x480 frame with 8 classes: it runs inside ``_fuse_labels_``'s kernel)."""
    w_old = weight.index_select(0, idx)
    old = probs.index_select(0, idx)
    if image.dtype.is_floating_point:
        obs = image.index_select(0, pix)
    else:  # class ids: one-hot rows made here, not read from an (H W, C) image
        ids = image.index_select(0, pix)
        obs = (ids[:, None] == torch.arange(probs.shape[1], device=ids.device)).to(probs.dtype)
    if rule == "average":
        new = (old * w_old[:, None] + obs) / (w_old[:, None] + 1)
    else:
        prior = torch.where(w_old[:, None] > 0, old, torch.full_like(old, 1.0 / probs.shape[1]))
        new = torch.softmax(torch.log(prior.clamp_min(1e-30)) + torch.log(obs.clamp_min(_MIN_LIKELIHOOD)), 1)
    return new, (w_old + 1).clamp(max=cap)


@dataclass
class VolumeConfig:
    voxel_size: float = 0.005  # metres
    dims: tuple[int, int, int] = (256, 256, 256)  # nx, ny, nz: the dense box (sparse has none)
    truncation: float = 0.04  # metres (PROTOCOL.md)
    max_weight: float = 50.0  # TSDF weight cap (PROTOCOL.md)
    label_max_weight: float = 100.0  # class-probability weight cap (PROTOCOL.md)
    bilinear_depth: bool = True  # depth at a voxel's projection: bilinear (see _depth_at) or nearest pixel
    label_band: float | None = None  # |sdf| below which labels are fused; None: the truncation (PROTOCOL.md)
    label_fusion: str = "average"  # average: the paper's running mean; bayes: a Bayesian update in log space (fuse_labels)
    kind: str = "sparse"  # sparse: 8^3-voxel blocks where the surface is (darnn.kinfu.sparse); dense: one box of dims voxels
    max_blocks: int | None = None  # sparse: at most this many blocks (None: as many as memory holds)

    def validate(self) -> None:
        if self.kind not in VOLUME_KINDS:
            raise ValueError(f"unknown volume {self.kind!r}; expected dense or sparse")
        if self.label_fusion not in LABEL_FUSION:
            raise ValueError(f"unknown label fusion {self.label_fusion!r}; expected average or bayes")
        if self.max_blocks is not None and self.max_blocks <= 0:
            raise ValueError(f"max_blocks must be positive, got {self.max_blocks}")


def _depth_at(depth: torch.Tensor, uf: torch.Tensor, vf: torch.Tensor, pix: torch.Tensor, bilinear: bool,
              trunc: float) -> torch.Tensor:
    """Depth at continuous pixel positions (V,): bilinear between the 4 neighbours where all four are
    measured and within half a truncation of each other (else the nearest pixel's, ``pix``): with
    pixels larger than voxels, the nearest pixel's depth on a slanted surface is off by up to half a
    pixel times the slope, which shifts the zero crossing."""
    flat = depth.reshape(-1)
    nearest = flat.index_select(0, pix)
    if not bilinear:
        return nearest
    h, w = depth.shape
    u0 = uf.floor().clamp(0, w - 2)
    v0 = vf.floor().clamp(0, h - 2)
    fu, fv = (uf - u0).clamp(0, 1), (vf - v0).clamp(0, 1)
    i00 = (v0 * w + u0).long()
    d00, d01 = flat.index_select(0, i00), flat.index_select(0, i00 + 1)
    d10, d11 = flat.index_select(0, i00 + w), flat.index_select(0, i00 + w + 1)
    lo = torch.minimum(torch.minimum(d00, d01), torch.minimum(d10, d11))
    hi = torch.maximum(torch.maximum(d00, d01), torch.maximum(d10, d11))
    top, bottom = torch.lerp(d00, d01, fu), torch.lerp(d10, d11, fu)
    smooth = (lo > 0) & (hi - lo < 0.5 * trunc)
    return torch.where(smooth, torch.lerp(top, bottom, fv), nearest)


@Fused.dynamic("nbx", "nby", "nbz")
def _band_block_ids(depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor, origin: torch.Tensor, block: float,
                    trunc: float, nbx: int, nby: int, nbz: int) -> torch.Tensor:
    """Flat block index (5 H W,) of 5 points per pixel over [d - trunc, d + trunc] along its ray (world
    frame, blocks of ``block`` metres from ``origin``, nbx x nby x nbz of them); nbx * nby * nbz for the
    points outside the grid and for pixels without depth."""
    h, w = depth.shape
    v, u = torch.meshgrid(torch.arange(h, device=depth.device, dtype=depth.dtype),
                          torch.arange(w, device=depth.device, dtype=depth.dtype), indexing="ij")
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]  # rays with z = 1
    s = depth[None] + torch.linspace(-trunc, trunc, 5, device=depth.device, dtype=depth.dtype)[:, None, None]
    c = [(pose[i, 0] * x + pose[i, 1] * y + pose[i, 2]) * s + pose[i, 3] for i in range(3)]  # (5, h, w) world
    # Voxel index first (round to the nearest centre), then the block it lies in, as in integration.
    vox = [torch.round((c[i] - origin[i]) / (block / BLOCK)) for i in range(3)]
    b = [torch.div(vox[i], BLOCK, rounding_mode="floor").long() for i in range(3)]
    inside = (depth[None] > 0) & (b[0] >= 0) & (b[0] < nbx) & (b[1] >= 0) & (b[1] < nby) & (b[2] >= 0) & (b[2] < nbz)
    return torch.where(inside, (b[2] * nby + b[1]) * nbx + b[0], nbx * nby * nbz).reshape(-1)


def occupied_cells(cells: torch.Tensor, total: int) -> torch.Tensor:
    """The distinct values below ``total`` of cells (N,) int64 in [0, total], ascending (the value ``total``
    collects samples to ignore): marked in a flag per cell and read back, linear in N where a sort is not."""
    marks = torch.zeros(total + 1, dtype=torch.bool, device=cells.device).index_fill_(0, cells, True)
    return marks[:total].nonzero().squeeze(1)


@Fused
def _project_voxels(corner: torch.Tensor, offsets: torch.Tensor, depth: torch.Tensor, K: torch.Tensor,
                    bilinear: bool, trunc: float):
    """The voxels of M blocks against one depth image. corner (3, M): camera coordinates of each block's
    first voxel; offsets (3, 512): the block's voxels relative to it, in the camera. Returns, per voxel
    (V = 512 M, block-major): projective sdf (V,) (depth minus z, along the optical axis), the nearest
    pixel (V,), and whether the voxel is updated (V,): in front of the camera, inside the image, with a
    measurement, and no more than one truncation behind it."""
    # a block's 512 voxels as a constant of the kernel: with a symbol, each voxel's block and place in it took
    # two integer divisions and its offsets a gather (1.3x the time of a 160x120 frame's 1600 blocks)
    offsets = offsets.reshape(3, BLOCK ** 3)
    cam = (corner[:, :, None] + offsets[:, None, :]).reshape(3, -1)  # rows: the fast layout on a CPU
    z = cam[2]
    h, w = depth.shape
    zs = z.clamp_min(1e-6)
    uf, vf = cam[0] / zs * K[0, 0] + K[0, 2], cam[1] / zs * K[1, 1] + K[1, 2]
    u, v = torch.round(uf).long(), torch.round(vf).long()
    seen = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    pix = v.clamp(0, h - 1) * w + u.clamp(0, w - 1)
    d = _depth_at(depth, uf, vf, pix, bilinear, trunc)
    sdf = d - z
    return sdf, pix, seen & (d > 0) & (sdf >= -trunc)


def tsdf_update(tsdf: torch.Tensor, weight: torch.Tensor, sdf: torch.Tensor, trunc: float, max_weight: float):
    """The running average of one observation: TSDF and weight (any shape, alike) after ``sdf`` (metres,
    truncated to 1 at ``trunc``) with weight 1, the weight capped at ``max_weight``."""
    return (tsdf * weight + (sdf / trunc).clamp(max=1.0)) / (weight + 1), (weight + 1).clamp(max=max_weight)


@Fused
def _running_average(tsdf: torch.Tensor, weight: torch.Tensor, idx: torch.Tensor, sdf: torch.Tensor, trunc: float,
                     max_weight: float):
    """New TSDF and weight values (V,) of the voxels ``idx`` after one observation ``sdf`` (V,) each."""
    return tsdf_update(tsdf.index_select(0, idx), weight.index_select(0, idx), sdf, trunc, max_weight)


class TSDFVolume:
    """TSDF, weights and (optionally) class probabilities over a box.

    origin: (3,) world position of voxel (0, 0, 0)'s centre; num_classes 0 keeps no labels.
    """

    def __init__(self, cfg: VolumeConfig, origin, num_classes: int = 0, device="cpu"):
        self.cfg = cfg
        self.device = torch.device(device)
        self.origin = torch.as_tensor(origin, dtype=torch.float32, device=self.device).reshape(3)
        nx, ny, nz = cfg.dims
        if any(n % BLOCK for n in cfg.dims):
            raise ValueError(f"volume dims {cfg.dims} must be multiples of {BLOCK}")
        # TSDF and weight as the two channels of one tensor: ray marching samples both at once.
        self.grid = torch.zeros(2, nz, ny, nx, device=self.device)
        self.grid[0] = 1.0
        self.num_classes = num_classes
        self.probs = torch.zeros(num_classes, nz, ny, nx, device=self.device) if num_classes else None
        self.label_weight = torch.zeros(nz, ny, nx, device=self.device) if num_classes else None
        b = torch.arange(BLOCK, device=self.device)
        z, y, x = torch.meshgrid(b, b, b, indexing="ij")
        self._block_xyz = torch.stack([x, y, z], -1).reshape(-1, 3).float()  # (512, 3) voxel offsets in a block
        self._block_flat = ((z * ny + y) * nx + x).reshape(-1)  # and their flat offsets

    @property
    def tsdf(self) -> torch.Tensor:
        return self.grid[0]

    @property
    def weight(self) -> torch.Tensor:
        return self.grid[1]

    @property
    def nbytes(self) -> int:
        """Memory held by the map's tensors."""
        return sum(t.numel() * t.element_size() for t in (self.grid, self.probs, self.label_weight) if t is not None)

    @property
    def extent(self) -> torch.Tensor:
        """(3,) world position of the last voxel's centre."""
        return self.origin + self.cfg.voxel_size * (torch.tensor(self.cfg.dims, device=self.device) - 1)

    def to_normalized(self, points: torch.Tensor) -> torch.Tensor:
        """World points (..., 3) -> grid_sample coordinates in [-1, 1] (align_corners=True)."""
        return 2 * (points - self.origin) / (self.extent - self.origin) - 1

    def sample(self, points: torch.Tensor, what: str = "grid", mode: str = "bilinear") -> torch.Tensor:
        """Trilinear samples at world points (P, 3): (P, C) of ``grid`` (tsdf, weight), ``tsdf`` or
        ``probs``. Outside the box: zeros (so weight 0, unobserved)."""
        vol = {"grid": self.grid, "tsdf": self.grid[:1], "probs": self.probs}[what]
        g = self.to_normalized(points).reshape(1, 1, 1, -1, 3)
        return F.grid_sample(vol[None], g, mode=mode, padding_mode="zeros", align_corners=True)[0, :, 0, 0].T

    def _active_blocks(self, depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor, stride: int = 2) -> torch.Tensor:
        """(M, 3) x, y, z indices of the blocks that the truncation band of the depth image passes through:
        every ``stride``-th pixel's ray sampled at 5 points over [d - trunc, d + trunc] (spacing half a
        truncation, at most half a block), as voxel-hashing systems allocate blocks."""
        nb = [n // BLOCK for n in self.cfg.dims]
        ids = _band_block_ids(depth[::stride, ::stride], scale_intrinsics(K, stride), pose, self.origin,
                              self.cfg.voxel_size * BLOCK, self.cfg.truncation, nb[0], nb[1], nb[2])
        # the last cell collects the samples outside the box and the pixels without depth
        flat = occupied_cells(ids, nb[0] * nb[1] * nb[2])
        return torch.stack([flat % nb[0], (flat // nb[0]) % nb[1], flat // (nb[0] * nb[1])], -1)

    def integrate(self, depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor,
                  probs: torch.Tensor | None = None) -> int:
        """Fuse one depth image (H, W) seen from ``pose``; with ``probs`` (C, H, W) (or class ids (H, W), an
        integer tensor) also fuse class probabilities into the voxels within one truncation of the surface.
        Only voxels in blocks the truncation band passes through are visited (as voxel-hashing systems do;
        free space farther away is not carved), and of those only the ones that project into the image with
        a measurement. Returns the number of voxels updated."""
        K = K.to(self.device, torch.float32)
        pose = pose.to(self.device, torch.float32)
        depth = depth.to(self.device, torch.float32)
        R, t = pose[:3, :3], pose[:3, 3]
        if not (depth > 0).any():
            return 0
        blocks = self._active_blocks(depth, K, pose)  # (M, 3) x, y, z
        nx, ny, _ = self.cfg.dims
        # Voxels as block + offset: their flat indices and camera coordinates by one broadcast add each.
        first = blocks * BLOCK
        idx = (((first[:, 2] * ny + first[:, 1]) * nx + first[:, 0])[:, None] + self._block_flat).reshape(-1)
        # camera coordinates of each block's first voxel; _project_voxels adds the in-block offsets
        corner = R.T @ (self.origin + self.cfg.voxel_size * first.float() - t).T  # (3, M) first voxels
        sdf, pix, keep = _project_voxels(corner, self.cfg.voxel_size * R.T @ self._block_xyz.T, depth, K,
                                         self.cfg.bilinear_depth, self.cfg.truncation)
        trunc = self.cfg.truncation
        sel = keep.nonzero().squeeze(1)
        idx, sdf, pix = idx.index_select(0, sel), sdf.index_select(0, sel), pix.index_select(0, sel)
        tsdf = self.grid[0].view(-1)
        wgt = self.grid[1].view(-1)
        new, new_w = _running_average(tsdf, wgt, idx, sdf, trunc, self.cfg.max_weight)
        tsdf.index_copy_(0, idx, new)
        wgt.index_copy_(0, idx, new_w)
        if probs is not None and self.probs is not None:
            band = trunc if self.cfg.label_band is None else self.cfg.label_band
            near = (sdf.abs() < band).nonzero().squeeze(1)
            li, lp = idx.index_select(0, near), pix.index_select(0, near)
            # (N, C) rows of the class-major grid (grid_sample reads it so): strided, as fuse_labels allows
            fuse_labels(self.probs.view(self.num_classes, -1).T, self.label_weight.view(-1), li,
                        observation_rows(probs, self.device), self.cfg.label_fusion, self.cfg.label_max_weight, lp)
        return int(idx.numel())

    def surface_chunks(self):
        """Pieces for marching cubes, (world centre of the first voxel (3,), tsdf, weight) as (nz, ny, nx):
        the whole grid, once."""
        yield self.origin, self.tsdf, self.weight

    def labels_at(self, points: torch.Tensor) -> torch.Tensor:
        """Class of the map at world points (P, 3): argmax of the trilinearly interpolated probabilities;
        -1 where no label was fused nearby (or outside the box)."""
        p = self.sample(points, "probs")
        lab = p.argmax(-1)
        return torch.where(p.sum(-1) > 1e-6, lab, torch.full_like(lab, -1))

    def labels_for_frame(self, depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """2D labels from the map (H, W) long: each pixel's back-projection with ``pose`` looked up in the
        map; -1 where the pixel has no depth or the map has no label there."""
        depth = depth.to(self.device, torch.float32)
        pose = pose.to(self.device, torch.float32)
        pts = vertex_map(depth, K.to(self.device, torch.float32)).reshape(-1, 3) @ pose[:3, :3].T + pose[:3, 3]
        lab = self.labels_at(pts).reshape(depth.shape)
        return torch.where(depth > 0, lab, torch.full_like(lab, -1))
