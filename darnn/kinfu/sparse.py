"""A block-sparse TSDF volume with class probabilities (voxel hashing, Niessner et al. 2013): blocks of
8^3 voxels allocated on first touch near the measured surface, so memory follows the observed surface and
no box needs sizing. The same interface as the dense ``TSDFVolume`` (integrate, sample, labels at points
and for a frame, the surface for marching cubes, bytes used), on any device.

Voxel (ix, iy, iz) has its centre at ``voxel_size * (ix, iy, iz)`` (world metres: the grid is world-aligned,
so nothing depends on where a video starts). Its block is ``floor(i / 8)`` per axis; a block's key packs
its three indices, offset by 2^20, into one int64 (21 bits each: +-2^20 blocks of 8 voxels, 42 km at
5 mm). The index is the allocated keys kept sorted beside their storage slots (``BlockIndex``); lookups go
through a dense neighbour table over a box around the allocated blocks: per block of the box the slots of
itself and of its 7 neighbours in +x, +y, +z, so the 8 corners of a trilinear cell, which share a base block,
find their blocks in one row of 32 bytes (2.1x faster than a lookup per corner; 32 bytes a block of the box,
its margin of 1/8 of the extent each side included: about 45 MiB for a 4 x 4 x 3 m room at 5 mm, 180 MiB
for 8 x 8 x 3 m; written in place as blocks are added, rebuilt with a margin when one falls outside the box). Where the table would exceed ``BlockIndex.TABLE_CAP`` entries (a video
that wanders far), one ``torch.searchsorted`` on the sorted keys per corner. Both give the same slots
(tested). A frame's touched blocks are marked in the table's box (no sort). Storage grows by doubling: tsdf and weight (slots x 512), label weight, and
class probabilities (C, slots x 512). Unallocated voxels read as unobserved: TSDF 1, weight 0, no labels.
"""
from __future__ import annotations

import numpy as np
import torch

from scenegen.errors import UserError

from ..compiled import Fused, cpu_kernels_enabled, enabled
from ..device import match_numba_threads
from .preprocess import scale_intrinsics, vertex_map
from .volume import (BLOCK, VolumeConfig, _project_voxels, fuse_labels, observation_rows, occupied_cells,
                     tsdf_update)

BITS = 21
OFFSET = 1 << (BITS - 1)
VOXELS = BLOCK ** 3


def _cpu_kernels(t: torch.Tensor) -> bool:
    """Whether a step on t's device runs a numba kernel (``cpu_kernels``): on the CPU unless turned off."""
    return t.device.type == "cpu" and enabled() and cpu_kernels_enabled()


class MapFullError(UserError, RuntimeError):
    """The video needs more blocks than ``max_blocks`` allows (a one-line error at the command line)."""


def pack(b: torch.Tensor) -> torch.Tensor:
    """Block indices (..., 3) int64 -> keys (...) int64."""
    b = b + OFFSET
    return (b[..., 0] << (2 * BITS)) | (b[..., 1] << BITS) | b[..., 2]


def unpack(keys: torch.Tensor) -> torch.Tensor:
    """Keys (...) int64 -> block indices (..., 3) int64."""
    mask = (1 << BITS) - 1
    return torch.stack([(keys >> (2 * BITS)) & mask, (keys >> BITS) & mask, keys & mask], -1) - OFFSET


class BlockIndex:
    """Allocated block keys, sorted, and the storage slot of each (slots are given in allocation order)."""

    TABLE_CAP = 1 << 26  # entries of the neighbour table (256 MiB of int32: an 8 x 8 x 3 m room at 5 mm); beyond, the sorted keys
    MARGIN = 4  # blocks the table's box reaches past the allocated ones on every side (at least; 1/8 of the extent)

    def __init__(self, device: torch.device):
        self.keys = torch.zeros(0, dtype=torch.int64, device=device)
        self.slots = torch.zeros(0, dtype=torch.int64, device=device)
        self._table = None  # (table, bmin, dims), False (too large) or None (to build)

    def __len__(self) -> int:
        return int(self.keys.numel())

    def lookup(self, q: torch.Tensor) -> torch.Tensor:
        """Slots (N,) of keys q (N,), -1 where unallocated."""
        return _lookup(self.keys, self.slots, q)

    def insert(self, q: torch.Tensor, found: torch.Tensor | None = None) -> torch.Tensor:
        """Slots (N,) of unique keys q (N,), allocating the missing ones (the next free slots, in q's order);
        ``found``: ``lookup(q)`` where the caller has made it already."""
        s = self.lookup(q) if found is None else found
        new = s < 0
        if new.any():
            n = len(self)
            fresh = q[new]
            s = s.clone()
            s[new] = torch.arange(n, n + fresh.numel(), device=q.device)
            keys, order = torch.sort(torch.cat([self.keys, fresh]))
            self.keys, self.slots = keys, torch.cat([self.slots, s[new]])[order]
            self._update_table(unpack(fresh), s[new])
        return s

    def _update_table(self, coords: torch.Tensor, slots: torch.Tensor) -> None:
        """Enter new blocks (M, 3) with their slots (M,) into the table, or drop it to be rebuilt (with a
        fresh margin) when one lies outside its box: a video's first frames allocate most of its box, so the
        table is rebuilt a few times and otherwise written in place, 8 entries a new block."""
        if not self._table:  # not built yet, or too large (the box may fit now, or not: table() decides)
            self._table = None
            return
        table, bmin, dims = self._table
        r = coords - bmin  # as a base block (offset 0) each new block must lie inside, and 1 past the low end
        if not (((r >= 1) & (r < dims)).all()):
            self._table = None
            return
        if _cpu_kernels(table):  # the same writes in one kernel (8 indexed writes cost 0.4 ms a 160x120 frame)
            from .cpu_kernels import table_insert

            table_insert(table, r, slots, dims)
            return
        for k in range(8):
            off = torch.tensor([k & 1, (k >> 1) & 1, k >> 2], device=coords.device)
            b = r - off  # the base blocks whose neighbour k this block is
            table[((b[:, 2] * dims[1] + b[:, 1]) * dims[0] + b[:, 0]) * 8 + k] = slots.to(torch.int32)

    def table(self):
        """(table (X Y Z 8,) int32, bmin (3,) int64, dims (3,) int64): for every base block of a box around
        the allocated ones (x fastest, then y, z), the slots of its 8 neighbours (itself and +1 along x, y,
        z and their combinations, x the lowest bit of the neighbour's number; -1 unallocated), so the 8
        corners of a trilinear cell find their blocks in one row; None when it would exceed TABLE_CAP."""
        if self._table is None:
            self._table = False
            if len(self):
                coords = unpack(self.keys)
                lo, hi = coords.amin(0), coords.amax(0)
                margin = torch.clamp_min((hi - lo + 1) // 8, self.MARGIN)
                bmin, bmax = lo - margin, hi + margin
                dims = bmax - bmin + 1
                if 8 * int(dims.prod()) <= self.TABLE_CAP:
                    nx, ny, nz = (int(d) for d in dims)
                    own = torch.full((nz + 1, ny + 1, nx + 1), -1, dtype=torch.int32, device=self.keys.device)
                    r = coords - bmin
                    own[r[:, 2], r[:, 1], r[:, 0]] = self.slots.to(torch.int32)
                    t = torch.stack([own[(k >> 2):(k >> 2) + nz, ((k >> 1) & 1):((k >> 1) & 1) + ny, (k & 1):(k & 1) + nx]
                                     for k in range(8)], -1)
                    self._table = (t.reshape(-1).contiguous(), bmin, dims)
        return self._table or None

    def lookup_args(self) -> tuple[str, tuple]:
        """("table", (table, bmin, dims)) or ("sorted", (keys, slots)): what the lookup kernels take."""
        t = self.table()
        return ("table", t) if t is not None else ("sorted", (self.keys, self.slots))


def _lookup(keys: torch.Tensor, slots: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    if keys.numel() == 0:
        return torch.full_like(q, -1)
    pos = torch.searchsorted(keys, q).clamp_max(keys.numel() - 1)
    return torch.where(keys[pos] == q, slots[pos], torch.full_like(q, -1))


class _SortedLookup:
    """Block indices (..., 3) int64 -> slots (...) int64 (-1 unallocated), by the sorted keys."""

    def __init__(self, keys: torch.Tensor, slots: torch.Tensor):
        self.keys, self.slots = keys, slots

    def __call__(self, b: torch.Tensor) -> torch.Tensor:
        return _lookup(self.keys, self.slots, pack(b).reshape(-1)).view(b.shape[:-1])

    def corners(self, lo: list[torch.Tensor]):
        """The 8 corners (order z, y, x, x fastest) of the cells whose first voxels are lo = [ix, iy, iz]:
        per corner its flat storage index and whether it is allocated, one block lookup each."""
        return [_voxel_address(self, lo[0] + cx, lo[1] + cy, lo[2] + cz)
                for cz in (0, 1) for cy in (0, 1) for cx in (0, 1)]


class _TableLookup:
    """Block indices (..., 3) int64 -> slots (...) int64 (-1 unallocated), by the neighbour table
    (``BlockIndex.table``); its ``corners`` finds a cell's 8 corners from one row of it."""

    def __init__(self, table: torch.Tensor, bmin: torch.Tensor, dims: torch.Tensor):
        self.table, self.bmin, self.dims = table, bmin, dims

    def _row(self, b: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Row offsets (of 8 entries) of base blocks b = [bx, by, bz] and whether they lie in the box."""
        r = [b[i] - self.bmin[i] for i in range(3)]
        inside = ((r[0] >= 0) & (r[0] < self.dims[0]) & (r[1] >= 0) & (r[1] < self.dims[1])
                  & (r[2] >= 0) & (r[2] < self.dims[2]))
        r = [torch.minimum(r[i].clamp_min(0), self.dims[i] - 1) for i in range(3)]
        return ((r[2] * self.dims[1] + r[1]) * self.dims[0] + r[0]) * 8, inside

    def __call__(self, b: torch.Tensor) -> torch.Tensor:
        row, inside = self._row([b[..., 0], b[..., 1], b[..., 2]])
        s = self.table[row].long()
        return torch.where(inside, s, torch.full_like(s, -1))

    def corners(self, lo: list[torch.Tensor]):
        """As ``_SortedLookup.corners``: the cell's base block is that of its first voxel, and a corner lies
        in the next block along an axis only where the first voxel is its block's last (local index 7)."""
        b0 = [torch.div(li, BLOCK, rounding_mode="floor") for li in lo]
        row, inside = self._row(b0)
        local = [li - BLOCK * bi for li, bi in zip(lo, b0)]  # 0..7
        cross = [(li == BLOCK - 1).long() for li in local]
        out = []
        for cz in (0, 1):
            for cy in (0, 1):
                for cx in (0, 1):
                    step = [cross[0] * cx, cross[1] * cy, cross[2] * cz]  # 1: the corner is in the next block
                    slot = self.table[row + (step[2] * 4 + step[1] * 2 + step[0])].long()
                    lx, ly, lz = (local[0] + cx - BLOCK * step[0], local[1] + cy - BLOCK * step[1],
                                  local[2] + cz - BLOCK * step[2])
                    ok = inside & (slot >= 0)
                    out.append((slot.clamp_min(0) * VOXELS + (lz * BLOCK + ly) * BLOCK + lx, ok))
        return out


def sorted_lookup(keys: torch.Tensor, slots: torch.Tensor) -> _SortedLookup:
    """Block indices (..., 3) int64 -> slots (...) int64 (-1 unallocated), by the sorted keys."""
    return _SortedLookup(keys, slots)


def table_lookup(table: torch.Tensor, bmin: torch.Tensor, dims: torch.Tensor) -> _TableLookup:
    """Block indices (..., 3) int64 -> slots (...) int64 (-1 unallocated), by the neighbour table (BlockIndex.table)."""
    return _TableLookup(table, bmin, dims)


def block_lookup(kind: str, args: tuple):
    """The lookup for ``BlockIndex.lookup_args()``'s answer."""
    return table_lookup(*args) if kind == "table" else sorted_lookup(*args)


def _voxel_address(block_slot, ix, iy, iz):
    """Flat storage index of voxels (ix, iy, iz) (int64, any shape) and whether they are allocated;
    ``block_slot`` maps block indices (..., 3) to slots (``sorted_lookup``, ``table_lookup``)."""
    b = torch.stack([torch.div(ix, BLOCK, rounding_mode="floor"), torch.div(iy, BLOCK, rounding_mode="floor"),
                     torch.div(iz, BLOCK, rounding_mode="floor")], -1)
    slot = block_slot(b)
    local = ((iz - BLOCK * b[..., 2]) * BLOCK + (iy - BLOCK * b[..., 1])) * BLOCK + (ix - BLOCK * b[..., 0])
    return slot.clamp_min(0) * VOXELS + local, slot >= 0


def sparse_trilinear(block_slot, flat, vs: float, p: list[torch.Tensor], outside: float) -> torch.Tensor:
    """Values of ``flat`` (slots x 512,), or of each column of ``flat`` (slots x 512, C), trilinear between voxel
    centres at world points p = [x, y, z] (each of one shape S): S, or (*S, C); unallocated corners count
    as ``outside`` (1: unobserved TSDF; no default: inside a compiled kernel torch.compile would make a float
    default an input, not a constant). ``block_slot``: see ``_voxel_address``. The corners are looked up
    once for all C columns."""
    out = None
    for idx, ok, wgt in _corner_terms(block_slot, vs, p):
        val = flat.index_select(0, idx.reshape(-1)).view(*idx.shape, *flat.shape[1:])
        if flat.dim() > 1:
            ok, wgt = ok[..., None], wgt[..., None]
        term = torch.where(ok, val, outside) * wgt
        out = term if out is None else out + term
    return out


def _corner_terms(block_slot, vs: float, p: list[torch.Tensor]):
    """The 8 trilinear corners of world points p = [x, y, z] (each of one shape S), in a fixed order: per
    corner its flat storage index S, whether it is allocated S, and its weight S."""
    g = [pi / vs for pi in p]
    lo = [gi.floor() for gi in g]
    f = [gi - li for gi, li in zip(g, lo)]
    lo = [li.long() for li in lo]
    for k, (idx, ok) in enumerate(block_slot.corners(lo)):
        cx, cy, cz = k & 1, (k >> 1) & 1, k >> 2
        yield idx, ok, (f[0] if cx else 1 - f[0]) * (f[1] if cy else 1 - f[1]) * (f[2] if cz else 1 - f[2])


def _labels(p: torch.Tensor) -> torch.Tensor:
    """Class (P,) of class probabilities p (P, C); -1 where no label was fused nearby."""
    lab = p.argmax(1)
    return torch.where(p.sum(1) > 1e-6, lab, torch.full_like(lab, -1))


def _corners(block_slot, vs: float, p: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """The 8 trilinear corners of world points p = [x, y, z] ((S,) each): flat storage indices (8, S) and
    weights (8, S), 0 at unallocated corners (which then add nothing, as ``sparse_trilinear``'s outside 0)."""
    terms = list(_corner_terms(block_slot, vs, p))
    return torch.stack([i for i, _, _ in terms]), torch.stack([torch.where(ok, w, 0.0) for _, ok, w in terms])


# The class of the probabilities interpolated at world points in two fused loops: the corners' addresses
# and weights once per point, then the classes' gathers and the argmax. In one loop the reduction over the
# classes recomputed the eight block lookups for every class (2.7x slower on a 640x480 frame).
@Fused
def _corners_sorted(keys, slots, vs: float, x, y, z):
    return _corners(sorted_lookup(keys, slots), vs, [x, y, z])


@Fused.on_cpu("darnn.kinfu.cpu_kernels:corners")
def _corners_table(table, bmin, dims, vs: float, x, y, z):
    return _corners(table_lookup(table, bmin, dims), vs, [x, y, z])


@Fused.on_cpu("darnn.kinfu.cpu_kernels:corner_labels")
def _corner_labels(probs: torch.Tensor, idx: torch.Tensor, wgt: torch.Tensor) -> torch.Tensor:
    """Class (S,) of probs (N, C) interpolated with corners idx, wgt (8, S) (``_corners``); -1 where none."""
    p = probs[idx[0]] * wgt[0][:, None]
    for k in range(1, 8):  # the corners' order of sparse_trilinear: the same sums
        p = p + probs[idx[k]] * wgt[k][:, None]
    return _labels(p)


def _band_blocks(depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor, vs: float, trunc: float):
    """Block indices [bx, by, bz] ((5, H, W) int64 each) of 5 points per pixel over [d - trunc, d + trunc]
    along its ray (world frame), each point's nearest voxel then its block, as integration visits voxels."""
    h, w = depth.shape
    v, u = torch.meshgrid(torch.arange(h, device=depth.device, dtype=depth.dtype),
                          torch.arange(w, device=depth.device, dtype=depth.dtype), indexing="ij")
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    s = depth[None] + torch.linspace(-trunc, trunc, 5, device=depth.device, dtype=depth.dtype)[:, None, None]
    c = [(pose[i, 0] * x + pose[i, 1] * y + pose[i, 2]) * s + pose[i, 3] for i in range(3)]
    return [torch.div(torch.round(ci / vs), BLOCK, rounding_mode="floor").long() for ci in c]


@Fused.on_cpu("darnn.kinfu.cpu_kernels:band_block_keys")
def _band_block_keys(depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor, vs: float, trunc: float) -> torch.Tensor:
    """Block keys (5 H W,) of ``_band_blocks``; -1 for pixels without depth."""
    keys = pack(torch.stack(_band_blocks(depth, K, pose, vs, trunc), -1))
    return torch.where((depth[None] > 0).expand_as(keys), keys, torch.full_like(keys, -1)).reshape(-1)


@Fused  # on the CPU, cpu_kernels.band_box_keys marks the cells itself (SparseTSDFVolume._band_keys)
def _band_box_cells(depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor, vs: float, trunc: float,
                    bmin: torch.Tensor, dims: torch.Tensor):
    """The blocks of ``_band_blocks`` as cells of a box of blocks (first block bmin (3,), dims (3,) blocks
    along x, y, z): (cells (5 H W,) int64, x slowest and z fastest, so that ascending cells are ascending
    keys; X Y Z for samples without depth or outside the box), and the number of samples with depth that
    fall outside the box."""
    b = _band_blocks(depth, K, pose, vs, trunc)
    r = [b[i] - bmin[i] for i in range(3)]
    valid = (depth[None] > 0).expand_as(r[0])
    inside = valid & (r[0] >= 0) & (r[0] < dims[0]) & (r[1] >= 0) & (r[1] < dims[1]) & (r[2] >= 0) & (r[2] < dims[2])
    cells = torch.where(inside, (r[0] * dims[1] + r[1]) * dims[2] + r[2], dims[0] * dims[1] * dims[2])
    return cells.reshape(-1), (valid & ~inside).sum()


@Fused
def _block_running_average_(tsdf: torch.Tensor, weight: torch.Tensor, slots: torch.Tensor, sdf: torch.Tensor,
                            keep: torch.Tensor, trunc: float, max_weight: float) -> None:
    """In place, the TSDF and weights (slots x 512,) of the blocks in ``slots`` (M,) after one observation
    sdf (M 512,) at the voxels kept (M 512,) bool, the others as they were: the dense volume's update
    (``tsdf_update``), a block's row (512 voxels, contiguous in storage) read and written whole, in the
    kernel's one loop (row copies instead of gathering and scattering the kept voxels one by one)."""
    rows_t, rows_w = tsdf.view(-1, VOXELS), weight.view(-1, VOXELS)  # 512 a constant: no division per voxel
    old_t, old_w = rows_t.index_select(0, slots), rows_w.index_select(0, slots)
    keep = keep.view(-1, VOXELS)
    new, new_w = tsdf_update(old_t, old_w, sdf.view(-1, VOXELS), trunc, max_weight)
    rows_t.index_put_((slots,), torch.where(keep, new, old_t))
    rows_w.index_put_((slots,), torch.where(keep, new_w, old_w))


@Fused
def _voxel_slots(slots: torch.Tensor, near: torch.Tensor) -> torch.Tensor:
    """Storage positions (L,) of voxels ``near`` (L,), flat positions among the blocks ``slots`` (M,) x 512."""
    return slots.index_select(0, torch.div(near, VOXELS, rounding_mode="floor")) * VOXELS + near % VOXELS


class SparseTSDFVolume:
    """TSDF, weights and (optionally) class probabilities in 8^3-voxel blocks allocated near the surface.

    ``max_blocks`` (default ``cfg.max_blocks``) caps the blocks (memory: ``bytes_per_block`` each); a video that
    needs more stops with ``MapFullError``. Attributes shared with ``TSDFVolume``: ``cfg``, ``device``,
    ``num_classes``, ``probs`` (None without labels; here (slots x 512, C), where the dense grid's are
    (C, nz, ny, nx)), ``origin`` and ``extent`` (the allocated blocks' first and last voxel centres)."""

    def __init__(self, cfg: VolumeConfig, num_classes: int = 0, device="cpu", max_blocks: int | None = None,
                 capacity: int = 1024):
        self.cfg, self.num_classes = cfg, num_classes
        self.device = torch.device(device)
        self.max_blocks = max_blocks if max_blocks is not None else cfg.max_blocks
        self.index = BlockIndex(self.device)
        self.capacity = 0
        self.tsdf = torch.zeros(0, device=self.device)
        self.weight = torch.zeros(0, device=self.device)
        # (N, C): a voxel's classes side by side, as label fusion gathers them (volume.fuse_labels)
        self.probs = torch.zeros(0, num_classes, device=self.device) if num_classes else None
        self.label_weight = torch.zeros(0, device=self.device) if num_classes else None
        self._grow(min(capacity, self.max_blocks or capacity))
        b = torch.arange(BLOCK, device=self.device)
        z, y, x = torch.meshgrid(b, b, b, indexing="ij")
        self._block_xyz = torch.stack([x, y, z], -1).reshape(-1, 3).float()  # (512, 3), local flat order (z, y, x)

    @property
    def bytes_per_block(self) -> int:
        return VOXELS * 4 * (2 + (self.num_classes + 1 if self.num_classes else 0))

    @property
    def blocks(self) -> int:
        return len(self.index)

    @property
    def nbytes(self) -> int:
        """Memory held by the map's storage (its allocated capacity) and index."""
        return self.capacity * self.bytes_per_block + 16 * len(self.index)

    def _grow(self, needed: int) -> None:
        if self.max_blocks is not None and needed > self.max_blocks:
            raise MapFullError(f"the map needs {needed} blocks of {BLOCK}^3 voxels, more than --max-blocks "
                               f"{self.max_blocks} ({self.max_blocks * self.bytes_per_block / 2 ** 30:.2f} GiB); "
                               f"raise it, or use larger voxels")
        if needed <= self.capacity:
            return
        cap = max(needed, 2 * self.capacity)
        if self.max_blocks is not None:
            cap = min(cap, self.max_blocks)
        extra = (cap - self.capacity) * VOXELS

        def grown(t: torch.Tensor, fill: float) -> torch.Tensor:  # one pass over the old rows, one over the new
            out = torch.empty((t.shape[0] + extra, *t.shape[1:]), device=self.device)
            out[:t.shape[0]].copy_(t)
            out[t.shape[0]:].fill_(fill)
            return out

        self.tsdf, self.weight = grown(self.tsdf, 1.0), grown(self.weight, 0.0)
        if self.num_classes:
            self.probs, self.label_weight = grown(self.probs, 0.0), grown(self.label_weight, 0.0)
        self.capacity = cap

    def block_coords(self) -> torch.Tensor:
        """(M, 3) int64 indices of the allocated blocks, in slot order."""
        coords = torch.zeros(len(self.index), 3, dtype=torch.int64, device=self.device)
        coords[self.index.slots] = unpack(self.index.keys)
        return coords

    @property
    def origin(self) -> torch.Tensor:
        if not len(self.index):
            return torch.zeros(3, device=self.device)
        return self.cfg.voxel_size * BLOCK * unpack(self.index.keys).amin(0).float()

    @property
    def extent(self) -> torch.Tensor:
        if not len(self.index):
            return torch.zeros(3, device=self.device)
        return self.cfg.voxel_size * (BLOCK * (unpack(self.index.keys).amax(0) + 1) - 1).float()

    def integrate(self, depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor,
                  probs: torch.Tensor | None = None) -> int:
        """Fuse one depth image (H, W) seen from ``pose``, as ``TSDFVolume.integrate`` does, allocating the
        blocks its truncation band passes through. Returns the number of voxels updated."""
        K = K.to(self.device, torch.float32)
        pose = pose.to(self.device, torch.float32)
        depth = depth.to(self.device, torch.float32)
        if not (depth > 0).any():
            return 0
        vs, trunc = self.cfg.voxel_size, self.cfg.truncation
        keys = self._band_keys(depth[::2, ::2], scale_intrinsics(K, 2), pose)
        found = self.index.lookup(keys)
        self._grow(len(self.index) + int((found < 0).sum()))  # before the index changes
        slots = self.index.insert(keys, found)
        first = BLOCK * unpack(keys)  # (M, 3) each block's first voxel
        R, t = pose[:3, :3], pose[:3, 3]
        corner = R.T @ (vs * first.float() - t).T  # (3, M) camera coordinates of the first voxels
        offsets = vs * R.T @ self._block_xyz.T  # (3, 512) the block's voxels relative to its first
        labels = probs is not None and self.probs is not None
        band = trunc if self.cfg.label_band is None else self.cfg.label_band
        # on the CPU one kernel (sparse_kernels), the same map; DARNN_CPU_KERNELS=0: the torch path, as on CUDA
        if cpu_kernels_enabled() and self.device.type == "cpu" and self.cfg.label_fusion == "average":
            return self._integrate_cpu(slots, corner, offsets, depth, K, probs if labels else None, band)
        sdf, pix, keep = _project_voxels(corner, offsets, depth, K, self.cfg.bilinear_depth, trunc)
        _block_running_average_(self.tsdf, self.weight, slots, sdf, keep, trunc, self.cfg.max_weight)
        if labels:
            near = (keep & (sdf.abs() < band)).nonzero().squeeze(1)  # flat positions among the M blocks' voxels
            li = _voxel_slots(slots, near)
            fuse_labels(self.probs, self.label_weight, li, observation_rows(probs, self.device), self.cfg.label_fusion,
                        self.cfg.label_max_weight, pix.index_select(0, near))
        return int(keep.sum())

    def _integrate_cpu(self, slots, corner, offsets, depth, K, probs, band: float) -> int:
        """``integrate``'s update by ``sparse_kernels.integrate_blocks`` (the average label rule), on torch's
        number of threads: the compiled torch path's map bit for bit, in one pass over the blocks' voxels."""
        from . import sparse_kernels as sk

        match_numba_threads()
        f = np.float32
        obs_p, obs_i, mode = np.zeros((1, 1), f), np.zeros(1, np.int64), sk.NO_LABELS
        if probs is not None:
            obs = observation_rows(probs, self.device)
            if obs.dtype.is_floating_point:
                obs_p, mode = obs.numpy(), sk.PROBABILITIES
            else:
                obs_i, mode = obs.numpy(), sk.CLASS_IDS
        labelled = mode != sk.NO_LABELS
        cfg = self.cfg
        return int(sk.integrate_blocks(
            self.tsdf.numpy(), self.weight.numpy(), self.probs.numpy() if labelled else np.zeros((1, 1), f),
            self.label_weight.numpy() if labelled else np.zeros(1, f), slots.contiguous().numpy(),
            corner.contiguous().numpy(), offsets.contiguous().numpy(), depth.contiguous().numpy(),
            f(K[0, 0]), f(K[1, 1]), f(K[0, 2]), f(K[1, 2]), f(cfg.truncation), f(cfg.max_weight), f(band), obs_p, obs_i,
            f(cfg.label_max_weight), mode, cfg.bilinear_depth))

    def _band_keys(self, depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """Sorted keys (M,) of the blocks the truncation band of depth (H, W) seen from ``pose`` passes through
        (``_band_blocks``). Within the neighbour table's box (every frame but the first few) each touched
        cell of the box is marked and the marks read back in order: linear in the samples, where
        ``torch.unique`` sorted them (4 of a 640x480 frame's 24 ms of integration); else by the sort."""
        vs, trunc = self.cfg.voxel_size, self.cfg.truncation
        box = self.index.table()
        if box is not None and _cpu_kernels(depth):  # the cells marked and read back in two kernels
            from .cpu_kernels import band_box_keys

            match_numba_threads()
            keys = band_box_keys(depth, K, pose, vs, trunc, box[1], box[2])
            if keys is not None:
                return keys
        elif box is not None:
            _, bmin, dims = box
            cells, outside = _band_box_cells(depth, K, pose, vs, trunc, bmin, dims)
            if not int(outside):
                c = occupied_cells(cells, int(dims.prod()))
                yz = dims[1] * dims[2]
                r = torch.stack([torch.div(c, yz, rounding_mode="floor"),
                                 torch.div(c % yz, dims[2], rounding_mode="floor"), c % dims[2]], -1)
                return pack(r + bmin)
        keys = _band_block_keys(depth, K, pose, vs, trunc)
        return torch.unique(keys[keys >= 0])

    def sample(self, points: torch.Tensor, what: str = "tsdf") -> torch.Tensor:
        """Trilinear samples at world points (P, 3): (P, 1) of ``tsdf`` or ``weight``, (P, C) of ``probs``;
        unallocated voxels count as unobserved (TSDF 1, weight 0, probabilities 0)."""
        p = list(points.to(self.device, torch.float32).T)
        look, vs = block_lookup(*self.index.lookup_args()), self.cfg.voxel_size
        if what == "tsdf":
            return sparse_trilinear(look, self.tsdf, vs, p, 1.0)[:, None]
        if what == "weight":
            return sparse_trilinear(look, self.weight, vs, p, 0.0)[:, None]
        if what == "probs":
            return sparse_trilinear(look, self.probs, vs, p, 0.0)
        raise ValueError(f"unknown field {what!r}")

    def labels_at(self, points: torch.Tensor) -> torch.Tensor:
        """Class of the map at world points (P, 3): argmax of the interpolated probabilities; -1 where none."""
        x, y, z = points.to(self.device, torch.float32).T.contiguous()
        kind, args = self.index.lookup_args()
        corners = _corners_table if kind == "table" else _corners_sorted
        return _corner_labels(self.probs, *corners(*args, self.cfg.voxel_size, x, y, z))

    def labels_for_frame(self, depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """2D labels (H, W) long from the map at each pixel's back-projection with ``pose``; -1 without depth
        or label."""
        depth = depth.to(self.device, torch.float32)
        pose = pose.to(self.device, torch.float32)
        pts = vertex_map(depth, K.to(self.device, torch.float32)).reshape(-1, 3) @ pose[:3, :3].T + pose[:3, 3]
        lab = self.labels_at(pts).reshape(depth.shape)
        return torch.where(depth > 0, lab, torch.full_like(lab, -1))

    def surface_chunks(self, size: int = 4):
        """The allocated region as dense pieces for marching cubes: per chunk of size^3 blocks (one voxel of
        overlap with the next chunk), (world centre of its first voxel (3,), tsdf (n, n, n), weight (n, n, n))
        as (z, y, x) arrays, n = size * 8 + 1."""
        coords = unpack(self.index.keys)
        if not coords.numel():
            return
        n = size * BLOCK + 1
        r = torch.arange(n, device=self.device)
        z, y, x = torch.meshgrid(r, r, r, indexing="ij")
        look = block_lookup(*self.index.lookup_args())
        for c in torch.unique(torch.div(coords, size, rounding_mode="floor"), dim=0):
            first = c * size * BLOCK
            idx, ok = _voxel_address(look, first[0] + x, first[1] + y, first[2] + z)
            flat = idx.reshape(-1)
            tsdf = torch.where(ok, self.tsdf.index_select(0, flat).view(ok.shape), 1.0)
            weight = torch.where(ok, self.weight.index_select(0, flat).view(ok.shape), 0.0)
            yield self.cfg.voxel_size * first.float(), tsdf, weight
