"""Trajectories: TUM files and the TUM benchmark's error measures (numpy).

Poses are camera-to-world (N, 4, 4). ATE follows the TUM RGB-D benchmark: the estimated positions are
aligned to the ground truth by the rigid motion minimising squared error (Horn's closed form, no
scale), then the RMSE of the position differences. RPE compares relative motions over ``delta`` frames.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation


def write_tum(path: Path | str, poses: np.ndarray, stamps: np.ndarray | None = None) -> None:
    """One line per pose: ``t tx ty tz qx qy qz qw`` (camera to world); written to a temporary name first."""
    path = Path(path)
    stamps = np.arange(len(poses), dtype=np.float64) if stamps is None else np.asarray(stamps, dtype=np.float64)
    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # x, y, z, w
    lines = ["# timestamp tx ty tz qx qy qz qw (camera to world)"]
    for s, T, qq in zip(stamps, poses, q):
        lines.append(" ".join(f"{v:.9f}" for v in (s, *T[:3, 3], *qq)))
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def read_tum(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """(stamps (N,), poses (N, 4, 4)) from a TUM trajectory file."""
    rows = [line.split() for line in Path(path).read_text().splitlines() if line.strip() and not line.startswith("#")]
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
    poses = np.tile(np.eye(4), (len(data), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(data[:, 4:8]).as_matrix()
    poses[:, :3, 3] = data[:, 1:4]
    return data[:, 0], poses


def horn_alignment(est: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), t (3,)) minimising sum |R est_i + t - gt_i|^2 over points (N, 3) (no scale)."""
    me, mg = est.mean(0), gt.mean(0)
    H = (est - me).T @ (gt - mg)
    U, _, Vt = np.linalg.svd(H)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ S @ U.T
    return R, mg - R @ me


def _known(poses: np.ndarray) -> np.ndarray:
    """(N,) bool: the pose (N, 4, 4) is known (no NaN: TUM frames outside the ground truth have none)."""
    return np.isfinite(poses).all(axis=(1, 2))


def ate(est: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Absolute trajectory error of poses (N, 4, 4) after Horn alignment: rmse, mean, median, max (metres),
    over the frames whose ground truth is known (``frames``)."""
    k = _known(gt) & _known(est)
    pe, pg = est[k, :3, 3], gt[k, :3, 3]
    R, t = horn_alignment(pe, pg)
    err = np.linalg.norm(pe @ R.T + t - pg, axis=1)
    return {"rmse": float(np.sqrt(np.mean(err ** 2))), "mean": float(err.mean()), "median": float(np.median(err)),
            "max": float(err.max()), "frames": int(k.sum())}


def rpe(est: np.ndarray, gt: np.ndarray, delta: int = 1) -> dict[str, float]:
    """Relative pose error over ``delta`` frames: translational RMSE (metres) and rotational RMSE (degrees),
    over the pairs whose ground truth is known at both ends."""
    k = _known(gt) & _known(est)
    pairs = [i for i in range(len(est) - delta) if k[i] and k[i + delta]]
    if not pairs:
        return {"trans_rmse": float("nan"), "rot_rmse_deg": float("nan")}
    inv = np.linalg.inv
    errs = [inv(inv(gt[i]) @ gt[i + delta]) @ (inv(est[i]) @ est[i + delta]) for i in pairs]
    errs = np.asarray(errs)
    trans = np.linalg.norm(errs[:, :3, 3], axis=1)
    cos = np.clip((np.trace(errs[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    rot = np.degrees(np.arccos(cos))
    return {"trans_rmse": float(np.sqrt(np.mean(trans ** 2))), "rot_rmse_deg": float(np.sqrt(np.mean(rot ** 2)))}
