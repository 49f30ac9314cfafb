"""Camera orbits of the ShapeNet Scene protocol."""
from __future__ import annotations

import numpy as np

from .config import CameraConfig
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
