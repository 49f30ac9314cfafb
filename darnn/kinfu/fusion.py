"""KinectFusion over a video: preprocessing, tracking (or dataset poses), TSDF and label fusion, raycasting.

``KinectFusion.process`` takes one frame at a time; the model maps it keeps (the surface raycast from
the last pose) serve tracking and the map-based data association of the DA-RNN.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from ..association import Association, associate, relative_pose
from .icp import ICPConfig, track
from .preprocess import bilateral_filter, depth_range, pyramid, scale_intrinsics, vertex_map
from .raycast import ModelMaps, raycast
from .sparse import SparseTSDFVolume
from .volume import TSDFVolume, VolumeConfig

POSE_MODES = ("gt", "icp")


@dataclass
class KinFuConfig:
    volume: VolumeConfig = field(default_factory=VolumeConfig)
    icp: ICPConfig = field(default_factory=ICPConfig)
    poses: str = "icp"  # icp: tracked; gt: the dataset's poses
    box_centre: tuple[float, float, float] | None = None  # world; None: the middle of the first frame's points
    levels: int = 3
    bilateral_radius: int = 2
    sigma_space: float = 4.5  # pixels
    sigma_depth: float = 0.03  # metres
    near: float = 0.25  # metres: the protocol's depth range
    far: float = 6.0
    constant_velocity: bool = True  # start ICP from the last motion applied again (else from the last pose)
    raycast_stride: int = 2  # tracking's model maps at 1/stride of the frame's size (every stride-th pixel)

    def validate(self) -> None:
        if self.poses not in POSE_MODES:
            raise ValueError(f"unknown pose mode {self.poses!r}; expected gt or icp")
        if len(self.icp.iterations) != self.levels or len(self.icp.max_distance) != self.levels:
            raise ValueError(f"ICP iterations and distances need one value per pyramid level ({self.levels})")
        self.volume.validate()


@dataclass
class FrameResult:
    pose: torch.Tensor  # (4, 4) camera to world used for this frame
    lost: bool
    reason: str = ""
    seconds: dict = field(default_factory=dict)  # per stage


class KinectFusion:
    """One video's map. K: (3, 3); frames (H, W) depth in metres."""

    def __init__(self, cfg: KinFuConfig, K: torch.Tensor, height: int, width: int, num_classes: int = 0,
                 device: torch.device | str = "cpu"):
        cfg.validate()
        self.cfg, self.height, self.width, self.num_classes = cfg, height, width, num_classes
        self.device = torch.device(device)
        self.K = torch.as_tensor(K, dtype=torch.float32, device=self.device)
        self.volume: TSDFVolume | SparseTSDFVolume | None = None
        self._maps: ModelMaps | None = None  # the model raycast from the last pose (``maps``)
        self._cast_due: tuple[torch.Tensor, torch.Tensor] | None = None  # (pose, depth) of a raycast not made yet
        self.cast_seconds = 0.0  # raycasting so far (it runs when its maps are first read: ``maps``)
        self._cast_reported = 0.0  # of which already in a FrameResult
        self.poses: list[torch.Tensor] = []
        self.lost: list[int] = []
        self._velocity = torch.eye(4, dtype=torch.float64, device=self.device)
        self._pending = None
        self._last_depth: torch.Tensor | None = None  # the last fused frame's depth (raycast hint)
        self._full: tuple[ModelMaps | None, torch.Tensor | None] = (None, None)  # full-size surface depth of maps

    def _make_volume(self, depth: torch.Tensor, pose: torch.Tensor) -> TSDFVolume | SparseTSDFVolume:
        vc = self.cfg.volume
        if vc.kind == "sparse":  # blocks wherever the surface is: no box to place
            return SparseTSDFVolume(vc, self.num_classes, self.device)
        if self.cfg.box_centre is not None:
            centre = torch.tensor(self.cfg.box_centre, dtype=torch.float32, device=self.device)
        else:
            # the middle of what the first frame sees (2-98th percentiles of its points, per axis): for a
            # table-top orbit, about the table's centre
            pts = vertex_map(depth, self.K)[depth > 0] @ pose[:3, :3].T + pose[:3, 3]
            if pts.shape[0]:
                q = torch.quantile(pts[torch.randperm(pts.shape[0], generator=torch.Generator().manual_seed(0))[:100_000]
                                       .to(pts.device)], torch.tensor([0.02, 0.98], device=pts.device), dim=0)
                centre = q.mean(0)
            else:
                centre = pose[:3, 3] + pose[:3, 2]
        half = vc.voxel_size * (torch.tensor(vc.dims, dtype=torch.float32, device=self.device) - 1) / 2
        return TSDFVolume(vc, centre - half, self.num_classes, self.device)

    def track(self, depth: torch.Tensor, pose: torch.Tensor | None = None) -> FrameResult:
        """Choose the next frame's pose. depth (H, W) metres; pose (4, 4): the dataset's (used for the first
        frame in every mode, so trajectories share the dataset's world, and for all frames in ``gt``
        mode). Call ``fuse`` next."""
        times: dict[str, float] = {}
        t0 = time.perf_counter()
        depth = depth_range(torch.as_tensor(depth, dtype=torch.float32, device=self.device), self.cfg.near, self.cfg.far)
        gt = None if pose is None else torch.as_tensor(pose, dtype=torch.float32, device=self.device)
        lost, reason = False, ""
        if self.volume is None:
            new_pose = gt if gt is not None else torch.eye(4, device=self.device)
            self.volume = self._make_volume(depth, new_pose)
        elif self.cfg.poses == "gt":
            if gt is None:
                raise ValueError("pose mode gt needs the dataset's pose of every frame")
            new_pose = gt
        else:
            smooth = bilateral_filter(depth, self.cfg.bilateral_radius, self.cfg.sigma_space, self.cfg.sigma_depth)
            pyr = pyramid(smooth, self.K, self.cfg.levels)
            times["preprocess"] = time.perf_counter() - t0
            last = self.poses[-1]
            init = last.double() @ self._velocity if self.cfg.constant_velocity else last.double()
            maps = self.maps  # the last frame's raycast, made now (its seconds are the raycast's, not tracking's)
            t0 = time.perf_counter()
            res = track(pyr, maps, last, init.float(), self.cfg.icp)
            times["track"] = time.perf_counter() - t0
            lost, reason = res.lost, res.reason
            new_pose = last if lost else res.pose
            if not lost:
                self._velocity = torch.linalg.inv(last.double()) @ new_pose.double()
        self._pending = FrameResult(new_pose, lost, reason, times), depth
        return self._pending[0]

    def fuse(self, probs: torch.Tensor | None = None, integrate: bool = True) -> FrameResult:
        """Integrate the tracked frame (and its class probabilities (C, H, W), or class ids (H, W) as an
        integer tensor) and raycast the model from its pose. A lost frame is not integrated and keeps the
        last model maps. ``integrate`` False: a frame tracked only (one between the frames a map is made
        of): its pose is kept and the next frame tracked against the model seen from it, as a handheld
        video needs every frame tracked even where only every N-th is mapped."""
        result, depth = self._pending
        t0 = time.perf_counter()
        if not result.lost and integrate:
            self.volume.integrate(depth, self.K, result.pose, probs)
        result.seconds["integrate"] = time.perf_counter() - t0
        if not result.lost:  # the model seen from this pose: cast when something reads it (``maps``)
            self._cast_due = (result.pose, depth)
            self._last_depth = depth
        result.seconds["raycast"] = self.cast_seconds - self._cast_reported  # casts made since the last fuse
        self._cast_reported = self.cast_seconds
        if result.lost:
            self.lost.append(len(self.poses))
        self.poses.append(result.pose)
        return result

    @property
    def maps(self) -> ModelMaps | None:
        """The map's surface seen from the last fused frame's pose (``raycast_stride``), for ICP and map-based
        association. Cast on first read after each fuse, not in it: with the dataset's poses and association
        between frames nothing reads it, and its 2.3 ms a 160x120 frame were spent for nothing."""
        if self._cast_due is not None:
            t0 = time.perf_counter()
            pose, depth = self._cast_due
            self._maps, self._cast_due = self.model_maps(pose, depth, self.cfg.raycast_stride), None
            self.cast_seconds += time.perf_counter() - t0
        return self._maps

    def model_maps(self, pose: torch.Tensor, hint: torch.Tensor | None, stride: int = 1) -> ModelMaps:
        """The map's surface seen from ``pose``, at 1/stride of the frame size (pixels (stride i, stride j),
        so K keeps its principal point in the same convention: fx/stride, cx/stride)."""
        h = None if hint is None else hint[::stride, ::stride]
        return raycast(self.volume, scale_intrinsics(self.K, stride), pose, -(-self.height // stride), -(-self.width // stride), hint=h,
                       near=self.cfg.near, far=self.cfg.far)

    def process(self, depth: torch.Tensor, pose: torch.Tensor | None = None,
                probs: torch.Tensor | None = None) -> FrameResult:
        """``track`` then ``fuse`` one frame."""
        self.track(depth, pose)
        return self.fuse(probs)

    def map_association(self, depth_cur: torch.Tensor, pose_cur: torch.Tensor,
                        grid: tuple[int, int] | None = None, prev_pose: torch.Tensor | None = None) -> Association:
        """The paper's map-based data association of the next frame (tracked, not yet fused) with the
        last one: its depth back-projected with ``pose_cur`` into the map and projected with the last pose,
        the depth test made against the map's surface seen from the last pose. ``prev_pose`` (4, 4): with
        an earlier frame than the last instead (the last labelled one, when frames between are fused
        unlabelled), the map's surface cast from it. ``grid`` (H', W'): both depths zero-padded at the
        bottom and right to a network's state grid first."""
        if self.maps is None:
            raise ValueError("map_association needs a processed frame first")
        d = torch.as_tensor(depth_cur, dtype=torch.float32, device=self.device)
        if prev_pose is None:
            ref, prev = self.poses[-1], self.surface_depth()
        else:
            t0 = time.perf_counter()
            ref = torch.as_tensor(prev_pose, dtype=torch.float32, device=self.device)
            prev = self.model_maps(ref, None).depth
            self.cast_seconds += time.perf_counter() - t0
        if grid is not None:
            pad = lambda t: F.pad(t, (0, grid[1] - t.shape[1], 0, grid[0] - t.shape[0]))  # noqa: E731
            d, prev = pad(d), pad(prev)
        rel = relative_pose(ref.double(), torch.as_tensor(pose_cur, device=self.device).double()).float()
        return associate(d[None], prev[None], self.K, rel)

    def surface_depth(self) -> torch.Tensor:
        """(H, W) depth of the map's surface seen from the last pose, at the frame's full size."""
        if self.cfg.raycast_stride == 1:
            return self.maps.depth
        maps = self.maps
        if self._full[0] is not maps:  # cast once per frame, on demand
            t0 = time.perf_counter()
            self._full = (maps, self.model_maps(self.poses[-1], self._last_depth).depth)
            self.cast_seconds += time.perf_counter() - t0
        return self._full[1]
