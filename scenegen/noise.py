"""Depth sensor noise on rendered depth (numpy): the Kinect v1 (structured light) and the Azure Kinect
(time of flight), from the published models (``../shared/formats/DEPTH-NOISE.md``; constants below).

``apply(model, depth, color, K, rng)`` returns the noisy depth; the same rng state gives the same bytes.
The per-pixel work is in ``scenegen.noise_kernels`` (numba); this module holds the models' constants, the
random draws and the planes OpenCV computes faster (each window's depth range).
The renderer gives each frame its own stream (seed, scene, frame, ``STREAM``), so the colour, label and
instance passes are the same with or without noise.

Kinect v1, in order: the incidence angle theta from the clean depth's normals; a lateral shift of every
pixel by N(0, sigma_L) pixels, sigma_L = 0.8 + 0.035 theta / (pi/2 - theta) (Nguyen et al. 2012), read
as the nearest pixel (no depths invented between surfaces); axial noise N(0, sigma_z), sigma_z = 0.0012 +
0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) theta^2 / (pi/2 - theta)^2 metres; disparity quantised to 1/8 pixel
(baseline 0.075 m, the IR camera's focal length 580 px at 640 wide; Handa et al. 2014); depth missing
outside 0.5-5 m, where theta exceeds 80 degrees, in the projector's shadow beside depth steps (the
projector sits one baseline to the camera's right: a background pixel is shadowed when a nearer pixel to
its right covers its projector column), and at depth edges where the dot pattern's window straddles two
surfaces (a step of over 10% of the depth within 2 pixels at 640 wide).

Azure Kinect (BlenderProc's model, Toelgyessy et al. 2021): a lateral shift of N(0, 0.25) pixels; axial
noise sigma_z = 0.0005 + 0.001 max(z - 0.5, 0) metres; flying pixels at edges (where the 3x3 neighbourhood
spans more than 5% of the depth, a value drawn between its nearest and farthest depth); holes where it
spans more than 0.8 m and on dark surfaces (grey level below 15 of 255).
"""
from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

MODELS = ("none", "kinect-v1", "azure")
STREAM = 0x6E6F6973  # "nois": the noise draws' own random stream, apart from the scene's

KINECT_V1 = {"lateral_px": (0.8, 0.035), "axial_m": (0.0012, 0.0019, 0.4, 0.0001), "baseline_m": 0.075,
             "ir_focal_px_at_640": 580.0, "disparity_step_px": 1 / 8, "range_m": (0.5, 5.0), "max_angle_deg": 80.0,
             "edge_step": 0.1, "edge_window_px_at_640": 2}
AZURE = {"lateral_px": 0.25, "axial_m": (0.0005, 0.001, 0.5), "flying_span": 0.05, "hole_span_m": 0.8,
         "dark_grey": 15}
CONSTANTS = {"none": {}, "kinect-v1": KINECT_V1, "azure": AZURE}


@lru_cache(maxsize=1)
def _normal_table() -> np.ndarray:
    """(65536,) float32: the standard normal's quantiles at (k + 1/2) / 65536 (inverse-transform sampling
    from 16-bit uniforms; tails cut at 4.32 sigma, the variance 0.99998)."""
    from scipy.special import ndtri

    return ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)


def uniform16(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """uint16 uniforms of ``shape``: the generator's raw 64-bit words cut in four (half the cost of
    ``rng.integers``)."""
    n = int(np.prod(shape))
    return rng.bit_generator.random_raw(-(-n // 4)).view(np.uint16)[:n].reshape(shape)


def normals(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """float32 N(0, 1) draws of ``shape``: the table's quantile at each 16-bit uniform (the kernels read
    the same table with the same uniforms)."""
    return _normal_table().take(uniform16(rng, shape).astype(np.intp))


def _slopes(K: np.ndarray, h: int, w: int) -> tuple:
    """The rays' slopes a (W,), b (H,) float32 and fx, fy as float32, for the kernels."""
    fx, fy, cx, cy = (float(K[i, j]) for i, j in ((0, 0), (1, 1), (0, 2), (1, 2)))
    return (((np.arange(w) - cx) / fx).astype(np.float32), ((np.arange(h) - cy) / fy).astype(np.float32),
            np.float32(fx), np.float32(fy))


def incidence(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) float32 angle (radians) between each pixel's ray and the surface normal, from central
    differences of the back-projected depth (H, W) metres (the border takes its inner neighbour's); pi/2
    where the depth or a neighbour's is missing."""
    from . import noise_kernels

    return noise_kernels.incidence(np.ascontiguousarray(depth, np.float32), *_slopes(K, *depth.shape))


def projector_shadow(depth: np.ndarray, K: np.ndarray, baseline: float, focal: float) -> np.ndarray:
    """(H, W) bool: pixels the projector, ``baseline`` metres to the camera's right, does not light. A pixel
    at column u and depth z lies on projector column u - f b / z; it is shadowed when some pixel to its right
    in the row lies on a projector column left of its own by over half a pixel (it is nearer and covers it)."""
    from . import noise_kernels

    return noise_kernels.shadow(np.ascontiguousarray(depth, np.float32), float(focal * baseline))


def _span(depth: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest and farthest measured depth (H, W) float32 in each pixel's (2 radius + 1)^2 window (0 counts
    as none; near is then the float32 maximum and far 0): OpenCV's erosion and dilation (SIMD: 1 ms where a
    kernel's loop took 7), whose border counts as the float32 maximum (minimum) and so drops out."""
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    near = cv2.erode(np.where(depth > 0, depth, np.finfo(np.float32).max), kernel)
    return near, cv2.dilate(np.maximum(depth, np.float32(0)), kernel)


def kinect_v1(depth: np.ndarray, K: np.ndarray, rng: np.random.Generator, c: dict = KINECT_V1) -> np.ndarray:
    """Kinect v1 depth (H, W) float32 metres from clean depth (module docstring)."""
    from . import noise_kernels

    h, w = depth.shape
    scale = w / 640.0
    a0, a1 = c["lateral_px"]
    bf_step = c["baseline_m"] * c["ir_focal_px_at_640"] * scale / c["disparity_step_px"]
    lo, hi = c["range_m"]
    z = np.ascontiguousarray(depth, np.float32)
    near, far = _span(z, max(1, int(round(c["edge_window_px_at_640"] * scale))))
    f = np.float32
    return noise_kernels.kinect(z, incidence(z, K), near, far,
                                projector_shadow(z, K, c["baseline_m"], c["ir_focal_px_at_640"] * scale),
                                uniform16(rng, (3, h, w)), _normal_table(), (f(a0), f(a1), f(scale)),
                                tuple(f(x) for x in c["axial_m"]), f(bf_step), (f(bf_step / hi), f(bf_step / lo)),
                                f(math.radians(c["max_angle_deg"])), f(c["edge_step"]))


def azure(depth: np.ndarray, color: np.ndarray, K: np.ndarray, rng: np.random.Generator,
          c: dict = AZURE) -> np.ndarray:
    """Azure Kinect depth (H, W) float32 metres from clean depth and the colour pass (module docstring)."""
    from . import noise_kernels

    h, w = depth.shape
    z = np.ascontiguousarray(depth, np.float32)
    near, far = _span(z, 1)
    f = np.float32
    # grey level 0.299 R + 0.587 G + 0.114 B, in thousandths, integers (in the kernel)
    return noise_kernels.azure(z, near, far, np.ascontiguousarray(color, np.uint8), 1000 * c["dark_grey"],
                               uniform16(rng, (4, h, w)), _normal_table(), f(c["lateral_px"] * w / 640.0),
                               tuple(f(x) for x in c["axial_m"]), f(c["flying_span"]), f(c["hole_span_m"]))


def apply(model: str, depth: np.ndarray, color: np.ndarray, K: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``depth`` (H, W) metres with the named sensor's noise; "none" returns it as it is."""
    if model == "none":
        return depth
    if model == "kinect-v1":
        return kinect_v1(depth, K, rng)
    if model == "azure":
        return azure(depth, color, K, rng)
    raise ValueError(f"unknown depth noise {model!r}; expected one of {', '.join(MODELS)}")


def frame_rng(seed: int, scene: int, frame: int) -> np.random.Generator:
    """The noise's own random stream for one frame: independent of the scene's draws and of the worker."""
    return np.random.default_rng([seed, scene, frame, STREAM])
