"""Camera tracking: projective point-to-plane ICP, frame to model, coarse to fine (torch, any device).

The model is the TSDF surface raycast from the previous pose (``raycast.ModelMaps``, world frame);
the frame is a depth pyramid. Correspondences are found by projecting the frame's points, moved by the
current estimate, into the model's image; pairs farther apart than the level's distance or with normals
more than ``max_angle_deg`` apart are rejected. Each iteration solves the 6x6 normal equations of the
linearised point-to-plane residuals for a left-multiplied increment.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from ..compiled import Fused
from .preprocess import normal_planes, vertex_planes
from .raycast import ModelMaps


@dataclass
class ICPConfig:
    iterations: tuple[int, ...] = (10, 5, 4)  # per level, finest first (processed coarse to fine)
    max_distance: tuple[float, ...] = (0.02, 0.04, 0.08)  # metres per level: the protocol's 2 cm cap at full size
    max_angle_deg: float = 20.0
    min_inliers: float = 0.05  # fraction of the frame's valid pixels needed at every level
    max_condition: float = 1e6  # of the 6x6 system: above it the motion is unconstrained
    max_rms: float = 0.01  # metres, final point-to-plane RMS above which the frame is lost
    min_update: float = 5e-5  # a level ends early once an increment moves less (radians + metres)


@dataclass
class TrackResult:
    pose: torch.Tensor  # (4, 4) camera to world (the initial pose when lost)
    lost: bool
    reason: str = ""
    inliers: int = 0
    rms: float = float("nan")
    condition: float = float("nan")
    levels: list = field(default_factory=list)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """(6,) twist (rotation vector, translation), float64 -> (4, 4) rigid transform (Rodrigues; the
    translation applied after the rotation, which is what the linearisation solves for)."""
    w, t = xi[:3], xi[3:]
    theta = float(np.linalg.norm(w))
    T = np.eye(4)
    if theta > 1e-12:
        k = w / theta
        Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        T[:3, :3] = np.eye(3) + math.sin(theta) * Kx + (1 - math.cos(theta)) * Kx @ Kx
    T[:3, 3] = t
    return T


@Fused.on_cpu("darnn.kinfu.cpu_kernels:frame_rows")
def _frame_rows(depth: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A pyramid level's vertex and normal maps as rows (6, H W), and which pixels have a normal (H W,)."""
    p = vertex_planes(depth, K)
    n, ok = normal_planes(p)
    return torch.stack(p + n).reshape(6, -1), ok.reshape(-1)


_UPPER = np.triu_indices(7)  # the 28 distinct entries of the symmetric 7 x 7 system


@Fused.dynamic("h", "w", cpu="darnn.kinfu.cpu_kernels:normal_equations")
def _normal_equations(C, src, src_n, table, mvalid, Km, h: int, w: int, dmax2: float, cos_max: float):
    """One ICP iteration's projective association and linear system. C (4, 4): frame to model camera;
    src, src_n: the frame's points and normals (3, P); table (6, h*w): the model's points and normals in
    its camera; mvalid (h*w,). Returns (28,) sums of J_i J_j over the accepted pairs (upper triangle of
    the 7 x 7 [J r]^T [J r], J = [q x n, n], r = (q - p) . n, so [:6, :6] = A, [:6, 6] = -b) and the
    number of pairs. Written entry by entry so that compiled it is one loop with no (7, P) temporary."""
    q = [C[i, 0] * src[0] + C[i, 1] * src[1] + C[i, 2] * src[2] + C[i, 3] for i in range(3)]
    z = q[2].clamp_min(1e-9)
    u = torch.round(q[0] / z * Km[0, 0] + Km[0, 2]).long()
    v = torch.round(q[1] / z * Km[1, 1] + Km[1, 2]).long()
    inside = (q[2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    pix = v.clamp(0, h - 1) * w + u.clamp(0, w - 1)
    p = [table[i].index_select(0, pix) for i in range(3)]
    n = [table[3 + i].index_select(0, pix) for i in range(3)]
    diff = [q[i] - p[i] for i in range(3)]
    rotated_dot = sum((C[i, 0] * src_n[0] + C[i, 1] * src_n[1] + C[i, 2] * src_n[2]) * n[i] for i in range(3))
    good = (inside & mvalid.index_select(0, pix) & (diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2] < dmax2)
            & (rotated_dot > cos_max))
    ng = [torch.where(good, n[i], 0.0) for i in range(3)]  # rejected pairs contribute zero rows
    J = [q[1] * ng[2] - q[2] * ng[1], q[2] * ng[0] - q[0] * ng[2], q[0] * ng[1] - q[1] * ng[0],
         ng[0], ng[1], ng[2], diff[0] * ng[0] + diff[1] * ng[1] + diff[2] * ng[2]]
    return torch.stack([(J[i] * J[j]).sum() for i in range(7) for j in range(i, 7)]), good.sum()


def track(frame: list[tuple[torch.Tensor, torch.Tensor]], model: ModelMaps, model_pose: torch.Tensor,
          init_pose: torch.Tensor, cfg: ICPConfig = ICPConfig()) -> TrackResult:
    """Pose of the frame (camera to world). frame: its depth pyramid [(depth (H_l, W_l), K_l)], finest
    first; model: maps raycast from ``model_pose`` (any resolution: every level looks its points up in
    them with the model's own intrinsics; point-to-plane residuals tolerate a correspondence that is
    off along the plane); init_pose: the starting estimate."""
    dev = model.depth.device
    M = model_pose.to(dev, torch.float64)
    # Solved in the model camera's frame: C = M^-1 T maps the frame's points there, where they are also
    # projected, so one transform per iteration serves both; T = M C at the end.
    # The 6x6 systems are solved on the host in float64 (numpy: a few microseconds a call, where torch's
    # small-tensor ops cost 0.3 ms an iteration); the kernels get C as float32 on the device.
    C = (torch.linalg.inv(M) @ init_pose.to(dev, torch.float64)).cpu().numpy()
    Cf = torch.from_numpy(C.astype(np.float32)).to(dev)
    cos_max = math.cos(math.radians(cfg.max_angle_deg))
    result = TrackResult(init_pose.clone(), lost=True)
    h, w = model.depth.shape
    Km = model.K.to(dev, torch.float32)
    Mi = torch.linalg.inv(M).float()
    # Model points and normals in its camera, as rows (6, HW): per-point work is done on (3, P) rows,
    # where the dot products are row sums and gathers are index_select, several times faster on the CPU
    # than (P, 3) layouts and advanced indexing.
    table = torch.cat([Mi[:3, :3] @ model.vertices.reshape(-1, 3).T + Mi[:3, 3:],
                       Mi[:3, :3] @ model.normals.reshape(-1, 3).T], 0)
    mvalid = (model.valid & (model.normals.abs().sum(-1) > 0)).reshape(-1)
    last = None
    for level in reversed(range(len(frame))):
        depth, K = frame[level]
        rows, has_normal = _frame_rows(depth, K)
        keep = has_normal.nonzero().squeeze(1)
        src = rows[:3].index_select(1, keep)  # (3, P)
        src_n = rows[3:].index_select(1, keep)
        need = max(int(cfg.min_inliers * int((depth > 0).sum())), 6)
        dmax2 = cfg.max_distance[level] ** 2
        done = 0
        for _ in range(cfg.iterations[level]):
            done += 1
            sums, count_t = _normal_equations(Cf, src, src_n, table, mvalid, Km, h, w, dmax2, cos_max)
            count = int(count_t)
            if count < need:
                result.reason = f"{count} correspondences at level {level} (need {need})"
                return result
            H = np.zeros((7, 7))
            H[_UPPER] = sums.double().cpu().numpy()
            H = H + np.triu(H, 1).T
            A, b = H[:6, :6], -H[:6, 6]
            eig = np.linalg.eigvalsh(A)
            cond = float(eig[-1] / max(eig[0], 1e-30))
            if cond > cfg.max_condition:
                result.reason = f"ill-conditioned at level {level} (condition {cond:.3g})"
                return result
            xi = np.linalg.solve(A, b)
            C = se3_exp(xi) @ C
            Cf = torch.from_numpy(C.astype(np.float32)).to(dev)
            last = (count, math.sqrt(H[6, 6] / count), cond)
            if float(np.abs(xi).max()) < cfg.min_update:
                break
        result.levels.append({"level": level, "iterations": done, "inliers": last[0], "rms": last[1]})
    T = M @ torch.from_numpy(C).to(dev)
    count, rms, cond = last
    result.inliers, result.rms, result.condition = count, rms, cond
    if rms > cfg.max_rms:
        result.reason = f"residual {rms * 1000:.1f} mm above {cfg.max_rms * 1000:.1f} mm"
        return result
    result.pose, result.lost, result.reason = T.to(init_pose.dtype), False, ""
    return result
