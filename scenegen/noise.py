"""Depth sensor noise on rendered depth (numpy): the Kinect v1 (structured light) and the Azure Kinect
(time of flight), from the published models (``../shared/formats/DEPTH-NOISE.md``; constants below).

``apply(model, depth, color, K, rng)`` returns the noisy depth; the same rng state gives the same bytes.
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


def normals(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """float32 N(0, 1) draws of ``shape``: a table lookup per 16-bit uniform, 4x faster than
    ``standard_normal`` (three planes of them a frame are a good part of the model's cost)."""
    return _normal_table().take(rng.integers(0, 65536, shape, dtype=np.uint16).astype(np.intp))


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


@lru_cache(maxsize=4)
def _rays(h: int, w: int, fx: float, fy: float, cx: float, cy: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The interior pixels' ray slopes a (1, W-2), b (H-2, 1) and |(a, b, 1)|^2 (H-2, W-2), float32."""
    a = ((np.arange(1, w - 1, dtype=np.float32) - np.float32(cx)) / np.float32(fx))[None, :]
    b = ((np.arange(1, h - 1, dtype=np.float32) - np.float32(cy)) / np.float32(fy))[:, None]
    return a, b, a * a + b * b + np.float32(1)


def incidence(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) float32 angle (radians) between each pixel's ray and the surface normal, from central
    differences of the back-projected depth (H, W) metres (the border takes its inner neighbour's); pi/2
    where the depth or a neighbour's is missing.

    With r = (a, b, 1) a pixel's ray, its neighbours' points are z r shifted by one pixel's slope, so the
    cross product of the two central differences reduces to n = (-A, -B, a A + b B + C) with
    A = fx (z_r - z_l)(z_d + z_u), B = fy (z_r + z_l)(z_d - z_u), C = (z_r + z_l)(z_d + z_u), and n . r = C:
    the same normal as the points' differences, from the depth planes alone (a render frame's budget)."""
    h, w = depth.shape
    z = depth.astype(np.float32, copy=False)
    if h < 3 or w < 3:
        return np.full((h, w), np.float32(np.pi / 2))
    a, b, rr = _rays(h, w, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
    zl, zr, zu, zd = z[1:-1, :-2], z[1:-1, 2:], z[:-2, 1:-1], z[2:, 1:-1]
    s, t = zr + zl, zd + zu
    big_a = np.subtract(zr, zl)  # in place from here on: fewer planes in flight, a third faster
    big_a *= t
    big_a *= np.float32(K[0, 0])
    big_b = np.subtract(zd, zu)
    big_b *= s
    big_b *= np.float32(K[1, 1])
    c = np.multiply(s, t, out=s)
    m = a * big_a
    m += b * big_b
    m += c
    m *= m
    np.multiply(big_a, big_a, out=big_a)
    np.multiply(big_b, big_b, out=big_b)
    norm2 = np.add(big_a, big_b, out=big_a)
    norm2 += m
    norm2 *= rr
    present = z > 0
    # the pixel and its four neighbours have depth (c > 0 then, and so is the norm): one erosion of the mask
    ok = cv2.erode(present.view(np.uint8), _CROSS)[1:-1, 1:-1].view(bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sqrt(norm2, out=norm2)
        np.divide(c, cos, out=cos)
        np.minimum(cos, np.float32(1), out=cos)
        cos[~ok] = 0  # pi/2 where not ok
    inner = np.pad(np.arccos(cos, out=cos), 1, mode="edge")
    inner[~present] = np.float32(np.pi / 2)
    return inner


def _shift(depth: np.ndarray, sigma: np.ndarray | float, rng: np.random.Generator) -> np.ndarray:
    """Each pixel takes the depth of the pixel at its position plus N(0, sigma) pixels (nearest, clamped)."""
    h, w = depth.shape
    du, dv = normals(rng, (2, h, w)) * sigma
    uu = np.clip(np.rint(np.arange(w, dtype=np.float32)[None, :] + du), 0, w - 1).astype(np.intp)
    vv = np.clip(np.rint(np.arange(h, dtype=np.float32)[:, None] + dv), 0, h - 1).astype(np.intp)
    return depth.ravel().take(vv * w + uu)


def _span(depth: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest and farthest measured depth (H, W) float32 in each pixel's (2 radius + 1)^2 window (0 counts
    as none) and where the window has none (H, W) bool (near is then the float32 maximum and far 0):
    OpenCV's erosion and dilation, whose border counts as the float32 maximum (minimum) and so drops out."""
    d = depth.astype(np.float32, copy=False)
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    top = np.finfo(np.float32).max
    near = cv2.erode(np.where(d > 0, d, top), kernel)
    far = cv2.dilate(np.maximum(d, np.float32(0)), kernel)
    return near, far, near >= top


def projector_shadow(depth: np.ndarray, K: np.ndarray, baseline: float, focal: float) -> np.ndarray:
    """(H, W) bool: pixels the projector, ``baseline`` metres to the camera's right, does not light. A pixel
    at column u and depth z lies on projector column u - f b / z; it is shadowed when some pixel to its right
    in the row lies on a projector column left of its own by over half a pixel (it is nearer and covers it)."""
    h, w = depth.shape
    with np.errstate(divide="ignore"):
        col = np.where(depth > 0, np.arange(w, dtype=np.float32)[None, :] - np.float32(focal * baseline) / depth,
                       np.float32(np.inf))
    right_min = np.minimum.accumulate(col[:, ::-1], axis=1)[:, ::-1]  # min over u2 >= u
    out = np.zeros((h, w), bool)  # the last column has nothing to its right
    col -= np.float32(0.5)
    np.less(right_min[:, 1:], col[:, :-1], out=out[:, :-1])  # min over u2 > u
    out &= depth > 0
    return out


def kinect_v1(depth: np.ndarray, K: np.ndarray, rng: np.random.Generator, c: dict = KINECT_V1) -> np.ndarray:
    """Kinect v1 depth (H, W) float32 metres from clean depth (module docstring)."""
    h, w = depth.shape
    scale = w / 640.0
    depth = depth.astype(np.float32, copy=False)
    theta = incidence(depth, K)
    t = np.minimum(theta, np.float32(np.radians(89.0)))
    ratio = t / (np.float32(np.pi / 2) - t)
    a0, a1 = c["lateral_px"]
    z = _shift(depth, (np.float32(a0) + np.float32(a1) * ratio) * np.float32(scale), rng)
    s0, s1, z0, s2 = (np.float32(v) for v in c["axial_m"])
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = s0 + s1 * (z - z0) ** 2 + s2 / np.sqrt(np.maximum(z, np.float32(1e-6))) * (ratio * ratio)
        z = z + normals(rng, (h, w)) * sigma
        # disparity bf / z rounded to steps: z = bf / (k step), k = rint(bf / (z step)); k = 0 where none
        bf_step = np.float32(c["baseline_m"] * c["ir_focal_px_at_640"] * scale / c["disparity_step_px"])
        k = np.rint(bf_step / np.where(z > 0, z, np.float32(np.inf)))
        z = bf_step / k
    lo, hi = c["range_m"]
    in_range = (k >= bf_step / np.float32(hi)) & (k <= bf_step / np.float32(lo))  # and k > 0: a depth
    missing = ~in_range | (depth <= 0) | (theta > np.float32(np.radians(c["max_angle_deg"])))
    missing |= projector_shadow(depth, K, c["baseline_m"], c["ir_focal_px_at_640"] * scale)
    near, far, _ = _span(depth, max(1, int(round(c["edge_window_px_at_640"] * scale))))
    missing |= (far - near) > np.float32(c["edge_step"]) * near  # negative where the window has no depth
    return np.where(missing, np.float32(0), z)


def azure(depth: np.ndarray, color: np.ndarray, K: np.ndarray, rng: np.random.Generator,
          c: dict = AZURE) -> np.ndarray:
    """Azure Kinect depth (H, W) float32 metres from clean depth and the colour pass (module docstring)."""
    h, w = depth.shape
    depth = depth.astype(np.float32, copy=False)
    z = _shift(depth, np.float32(c["lateral_px"] * w / 640.0), rng)
    lit = z > 0  # a pixel that took a missing neighbour's depth stays missing
    s0, s1, z0 = (np.float32(v) for v in c["axial_m"])
    z = z + normals(rng, (h, w)) * (s0 + s1 * np.maximum(z - z0, np.float32(0)))
    near, far, none = _span(depth, 1)
    span = np.where(none, np.float32(0), far - near)
    near[none] = 0
    flying = (depth > 0) & (span > np.float32(c["flying_span"]) * near) & (span <= np.float32(c["hole_span_m"]))
    z = np.where(flying, near + rng.random((h, w), dtype=np.float32) * span, z)
    # grey level 0.299 R + 0.587 G + 0.114 B in integers: exact, and no BLAS call (a matrix product here
    # woke OpenBLAS's threads, whose spinning took the other render worker's core: 0.7x the clean frames/s)
    rgb = color.astype(np.int32)
    dark = rgb[..., 0] * 299 + rgb[..., 1] * 587 + rgb[..., 2] * 114 < 1000 * c["dark_grey"]
    missing = (depth <= 0) | (span > np.float32(c["hole_span_m"])) | dark
    z[missing | ~lit | ~(z > 0)] = 0
    return z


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
