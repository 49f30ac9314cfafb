"""Camera paths: the ShapeNet Scene protocol's orbits and the room protocol's handheld walks."""
from __future__ import annotations

import numpy as np

from .config import CameraConfig, WalkConfig
from .geometry import look_at, spherical_to_cartesian


def orbit_poses(cfg: CameraConfig, frames: int, target: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Camera-to-world poses (frames, 4, 4), OpenCV axes, orbiting ``target`` (3,).

    The azimuth starts uniformly in [0, 360) and advances by
    ``azimuth_step + N(0, azimuth_noise)`` per frame; elevation starts uniformly
    in [elevation_min, elevation_max] and, like roll (starting at 0), takes
    N(0, noise) random-walk steps. The camera always looks at ``target`` from
    ``distance``.
    """
    az = np.empty(frames)
    el = np.empty(frames)
    roll = np.empty(frames)
    az[0] = rng.uniform(0.0, 360.0)
    el[0] = rng.uniform(cfg.elevation_min, cfg.elevation_max)
    roll[0] = 0.0
    steps = rng.normal(0.0, 1.0, size=(max(frames - 1, 0), 3))
    for t in range(1, frames):
        az[t] = az[t - 1] + cfg.azimuth_step + cfg.azimuth_noise * steps[t - 1, 0]
        el[t] = el[t - 1] + cfg.elevation_noise * steps[t - 1, 1]
        roll[t] = roll[t - 1] + cfg.roll_noise * steps[t - 1, 2]
    target = np.asarray(target, dtype=np.float64)
    poses = np.empty((frames, 4, 4))
    for t in range(frames):
        eye = target + spherical_to_cartesian(cfg.distance, np.radians(az[t]), np.radians(el[t]))
        poses[t] = look_at(eye, target, roll=np.radians(roll[t]))
    return poses


def loop_points(half: np.ndarray, centre: np.ndarray, wobble: float, phase: float, samples: int = 2048) -> np.ndarray:
    """(samples, 2) a closed loop: the rounded rectangle |x/a|^4 + |y/b|^4 = 1 of half sizes ``half`` (2,)
    about ``centre`` (2,), pulled inwards by up to ``wobble`` (a fraction) three times around."""
    t = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    unit = np.stack([np.sign(c) * np.abs(c) ** 0.5, np.sign(s) * np.abs(s) ** 0.5], axis=1)
    pull = 1.0 - wobble * (0.5 + 0.5 * np.sin(3 * t + phase))
    return centre + unit * half * pull[:, None]


def _smoothed_noise(rng: np.random.Generator, frames: int, dims: int, sigma_frames: float) -> np.ndarray:
    """(frames, dims) Gaussian noise low-passed by a Gaussian of ``sigma_frames``, rescaled to unit std."""
    radius = int(np.ceil(3 * sigma_frames))
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / max(sigma_frames, 1e-6)) ** 2)
    kernel /= np.linalg.norm(kernel)  # white noise of unit std stays unit std after the filter
    white = rng.normal(size=(frames + 2 * radius, dims))
    return np.stack([np.convolve(white[:, k], kernel, mode="valid") for k in range(dims)], axis=1)


def walk_poses(cfg: WalkConfig, frames: int, loop: np.ndarray, floor_z: float, targets: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
    """Camera-to-world poses (frames, 4, 4), OpenCV axes, of a person walking along ``loop`` (N, 2), world
    metres, at ``cfg.speed`` and ``cfg.fps``, in a random direction from a random start, holding the camera
    ``height_min``-``height_max`` above ``floor_z`` with the step's bob, its look-at point turning between
    ``targets`` (2, 3) world points, with the hand's smoothed shake in position, turn, tilt and roll."""
    closed = np.vstack([loop, loop[:1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    start, sign = rng.uniform(0.0, arc[-1]), float(rng.choice([-1.0, 1.0]))
    time = np.arange(frames) / cfg.fps
    s = np.mod(start + sign * cfg.speed * time, arc[-1])
    xy = np.stack([np.interp(s, arc, closed[:, k]) for k in range(2)], axis=1)
    height = rng.uniform(cfg.height_min, cfg.height_max)
    z = floor_z + height + cfg.bob * np.sin(2 * np.pi * 1.8 * time + rng.uniform(0, 2 * np.pi))
    eye = np.column_stack([xy, z]) + cfg.shake_position * _smoothed_noise(rng, frames, 3, cfg.shake_frames)
    weight = 0.5 - 0.5 * np.cos(2 * np.pi * time / cfg.look_period + rng.uniform(0, 2 * np.pi))
    look = targets[0] * (1 - weight[:, None]) + targets[1] * weight[:, None]
    turn, tilt, roll = np.radians(cfg.shake_angle) * _smoothed_noise(rng, frames, 3, cfg.shake_frames).T
    poses = np.empty((frames, 4, 4))
    for t in range(frames):
        pose = look_at(eye[t], look[t], roll=roll[t])
        ct, st, cp, sp = np.cos(turn[t]), np.sin(turn[t]), np.cos(tilt[t]), np.sin(tilt[t])
        shake = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]]) @ np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
        pose[:3, :3] = pose[:3, :3] @ shake  # about the camera's own y (turn) and x (tilt) axes
        poses[t] = pose
    return poses
