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


import numpy as np

MODELS = ("none", "kinect-v1", "azure")
STREAM = 0x6E6F6973  # "nois": the noise draws' own random stream, apart from the scene's

KINECT_V1 = {"lateral_px": (0.8, 0.035), "axial_m": (0.0012, 0.0019, 0.4, 0.0001), "baseline_m": 0.075,
             "ir_focal_px_at_640": 580.0, "disparity_step_px": 1 / 8, "range_m": (0.5, 5.0), "max_angle_deg": 80.0,
             "edge_step": 0.1, "edge_window_px_at_640": 2}
AZURE = {"lateral_px": 0.25, "axial_m": (0.0005, 0.001, 0.5), "flying_span": 0.05, "hole_span_m": 0.8,
         "dark_grey": 15}
CONSTANTS = {"none": {}, "kinect-v1": KINECT_V1, "azure": AZURE}


def incidence(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) float32 angle (radians) between each pixel's ray and the surface normal, from central
    differences of the back-projected depth (H, W) metres (the border takes its inner neighbour's); pi/2
    where the depth or a neighbour's is missing. float32 planes, interior only: a render frame's budget."""
    h, w = depth.shape
    z = depth.astype(np.float32)
    if h < 3 or w < 3:
        return np.full((h, w), np.float32(np.pi / 2))
    a = ((np.arange(w, dtype=np.float32) - np.float32(K[0, 2])) / np.float32(K[0, 0]))[None, :]
    b = ((np.arange(h, dtype=np.float32) - np.float32(K[1, 2])) / np.float32(K[1, 1]))[:, None]
    p = (a * z, b * z, z)  # the back-projected points as three planes
    dx = [c[1:-1, 2:] - c[1:-1, :-2] for c in p]  # central differences at the interior pixels
    dy = [c[2:, 1:-1] - c[:-2, 1:-1] for c in p]
    n = (dx[1] * dy[2] - dx[2] * dy[1], dx[2] * dy[0] - dx[0] * dy[2], dx[0] * dy[1] - dx[1] * dy[0])
    # the ray through a pixel is z (a, b, 1): z cancels from the cosine
    ra, rb = a[:, 1:-1], b[1:-1, :]
    dot = np.abs(n[0] * ra + n[1] * rb + n[2])
    norms = np.sqrt((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) * (ra * ra + rb * rb + 1))
    zi = z[1:-1, 1:-1]
    ok = (zi > 0) & (norms > 0) & (z[1:-1, 2:] > 0) & (z[1:-1, :-2] > 0) & (z[2:, 1:-1] > 0) & (z[:-2, 1:-1] > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        theta = np.where(ok, np.arccos(np.clip(dot / norms, 0.0, 1.0)), np.float32(np.pi / 2))
    inner = np.pad(theta.astype(np.float32), 1, mode="edge")
    return np.where(z > 0, inner, np.float32(np.pi / 2))


def _shift(depth: np.ndarray, sigma: np.ndarray | float, rng: np.random.Generator) -> np.ndarray:
    """Each pixel takes the depth of the pixel at its position plus N(0, sigma) pixels (nearest, clamped)."""
    h, w = depth.shape
    du, dv = rng.standard_normal((2, h, w), dtype=np.float32) * sigma
    uu = np.clip(np.rint(np.arange(w, dtype=np.float32)[None, :] + du), 0, w - 1).astype(np.intp)
    vv = np.clip(np.rint(np.arange(h, dtype=np.float32)[:, None] + dv), 0, h - 1).astype(np.intp)
    return depth.ravel().take(vv * w + uu)


def _span(depth: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest and farthest measured depth (H, W) in each pixel's (2 radius + 1)^2 window (0 counts as none;
    NaN where the window has no depth). Separable min and max filters: the nanmin/nanmax of the window."""
    from scipy.ndimage import maximum_filter, minimum_filter

    d = depth.astype(np.float32)
    size = 2 * radius + 1
    near = minimum_filter(np.where(d > 0, d, np.float32(np.inf)), size=size, mode="constant", cval=np.inf)
    far = maximum_filter(np.where(d > 0, d, np.float32(-np.inf)), size=size, mode="constant", cval=-np.inf)
    none = np.isinf(near)
    near[none] = np.nan
    far[none] = np.nan
    return near, far


def projector_shadow(depth: np.ndarray, K: np.ndarray, baseline: float, focal: float) -> np.ndarray:
    """(H, W) bool: pixels the projector, ``baseline`` metres to the camera's right, does not light. A pixel
    at column u and depth z lies on projector column u - f b / z; it is shadowed when some pixel to its right
    in the row lies on a projector column left of its own by over half a pixel (it is nearer and covers it)."""
    h, w = depth.shape
    with np.errstate(divide="ignore"):
        col = np.where(depth > 0, np.arange(w)[None, :] - focal * baseline / depth, np.inf)
    right_min = np.minimum.accumulate(col[:, ::-1], axis=1)[:, ::-1]  # min over u2 >= u
    after = np.concatenate([right_min[:, 1:], np.full((h, 1), np.inf)], 1)  # min over u2 > u
    return (depth > 0) & (after < col - 0.5)


def kinect_v1(depth: np.ndarray, K: np.ndarray, rng: np.random.Generator, c: dict = KINECT_V1) -> np.ndarray:
    """Kinect v1 depth (H, W) float32 metres from clean depth (module docstring)."""
    h, w = depth.shape
    scale = w / 640.0
    theta = incidence(depth, K)
    t = np.minimum(theta, np.float32(np.radians(89.0)))
    rest = np.float32(np.pi / 2) - t
    grazing = t * t / (rest * rest)
    a0, a1 = c["lateral_px"]
    z = _shift(depth.astype(np.float32), (np.float32(a0) + np.float32(a1) * t / rest) * np.float32(scale), rng)
    s0, s1, z0, s2 = (np.float32(v) for v in c["axial_m"])
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = s0 + s1 * (z - z0) ** 2 + s2 / np.sqrt(np.maximum(z, np.float32(1e-6))) * grazing
        z = z + rng.standard_normal((h, w), dtype=np.float32) * sigma
        bf = np.float32(c["baseline_m"] * c["ir_focal_px_at_640"] * scale)  # pixel-metres
        step = np.float32(c["disparity_step_px"])
        disparity = np.where(z > 0, bf / z, np.float32(0))
        quantised = np.rint(disparity / step) * step
        z = np.where(quantised > 0, bf / quantised, np.float32(0))
    lo, hi = c["range_m"]
    missing = (depth <= 0) | (z < lo) | (z > hi) | (theta > np.radians(c["max_angle_deg"]))
    missing |= projector_shadow(depth, K, c["baseline_m"], c["ir_focal_px_at_640"] * scale)
    near, far = _span(depth, max(1, int(round(c["edge_window_px_at_640"] * scale))))
    missing |= (far - near) > c["edge_step"] * near
    return np.where(missing, 0.0, z).astype(np.float32)


def azure(depth: np.ndarray, color: np.ndarray, K: np.ndarray, rng: np.random.Generator,
          c: dict = AZURE) -> np.ndarray:
    """Azure Kinect depth (H, W) float32 metres from clean depth and the colour pass (module docstring)."""
    h, w = depth.shape
    z = _shift(depth, c["lateral_px"] * w / 640.0, rng).astype(np.float64)
    s0, s1, z0 = c["axial_m"]
    z = np.where(z > 0, z + rng.normal(0.0, 1.0, (h, w)) * (s0 + s1 * np.maximum(z - z0, 0.0)), 0.0)
    near, far = _span(depth, 1)
    span = np.nan_to_num(far - near)
    flying = (depth > 0) & (span > c["flying_span"] * np.nan_to_num(near)) & (span <= c["hole_span_m"])
    z = np.where(flying, np.nan_to_num(near) + rng.uniform(0.0, 1.0, (h, w)) * span, z)
    grey = color.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    missing = (depth <= 0) | (span > c["hole_span_m"]) | (grey < c["dark_grey"])
    return np.where(missing, 0.0, z).astype(np.float32)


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
