"""Depth sensor noise on known geometry: planes facing the camera, a slanted plane, a step edge, dark
surfaces, and determinism; and `scenegen render --depth-noise` keeping every other pass."""
import numpy as np
import pytest

from conftest import run_cli
from scenegen import noise
from scenegen.geometry import intrinsics_matrix

W, H = 320, 240
K = intrinsics_matrix(350.0, 350.0, 159.5, 119.5)


def _plane(z0: float, slope: float = 0.0) -> np.ndarray:
    """Depth of the plane z = z0 + slope x (camera frame) at every pixel."""
    u = np.arange(W)[None, :].repeat(H, 0)
    rx = (u - K[0, 2]) / K[0, 0]
    return (z0 / (1 - slope * rx)).astype(np.float32)


def _kinect_sigma(z: float) -> float:
    """The Kinect v1 model's axial sigma at z facing the camera (Nguyen et al.; the disparity quantisation
    on top moves it by under 15% here: on a plane at one depth the rounding is the same for every pixel)."""
    s0, s1, z0, _ = noise.KINECT_V1["axial_m"]
    return s0 + s1 * (z - z0) ** 2


@pytest.mark.parametrize("z", [1.0, 2.0])
def test_kinect_v1_axial_sigma_of_a_facing_plane(z):
    clean = _plane(z)
    out = noise.kinect_v1(clean, K, np.random.default_rng(0))
    err = out[out > 0] - z
    assert (out > 0).mean() > 0.99 and abs(err.mean()) < 0.2 * _kinect_sigma(z)
    assert err.std() == pytest.approx(_kinect_sigma(z), rel=0.15)
    slanted = _plane(z, slope=1.2)  # about 50 degrees off the ray at the centre
    centre = np.s_[:, W // 2 - 20:W // 2 + 20]
    out_s = noise.kinect_v1(slanted, K, np.random.default_rng(0))
    es = (out_s - slanted)[centre][out_s[centre] > 0]
    assert es.std() > 1.2 * err.std()  # more noise at incidence


@pytest.mark.parametrize("z", [1.0, 2.0])
def test_azure_axial_sigma_of_a_facing_plane(z):
    out = noise.azure(_plane(z), np.full((H, W, 3), 128, np.uint8), K, np.random.default_rng(0))
    s0, s1, z0 = noise.AZURE["axial_m"]
    assert (out > 0).all() and (out - z).std() == pytest.approx(s0 + s1 * (z - z0), rel=0.15)


def _step():
    """A box face at 1 m (columns 100-219, rows 60-179) in front of a wall at 2 m."""
    d = np.full((H, W), 2.0, np.float32)
    d[60:180, 100:220] = 1.0
    return d


def test_a_step_edge_loses_depth_along_its_boundary():
    d = _step()
    out = noise.kinect_v1(d, K, np.random.default_rng(1))
    boundary = np.zeros_like(d, bool)
    boundary[59:181, [99, 100, 219, 220]] = True
    boundary[[59, 60, 179, 180], 99:221] = True
    assert (out[boundary] == 0).all()
    # the projector, a baseline to the right, shadows the wall left of the box: f b (1/1 - 1/2) pixels
    shadow = int(noise.KINECT_V1["baseline_m"] * noise.KINECT_V1["ir_focal_px_at_640"] * W / 640 * 0.5)
    assert (out[70:170, 100 - shadow + 2:98] == 0).mean() > 0.95
    assert (out[70:170, 225:235] > 0).mean() > 0.95  # right of the box: lit
    assert (out[70:170, 110:210] > 0).mean() > 0.99 and (out[5:50, 5:90] > 0).mean() > 0.99  # away from edges
    near = d.copy()
    near[60:180, 100:220] = 1.5  # a step of 0.5 m: flying pixels, not holes
    az = noise.azure(near, np.full((H, W, 3), 128, np.uint8), K, np.random.default_rng(1))
    edge = az[70:170, [99, 100]]
    flying = (edge > 1.52) & (edge < 1.98)  # between the two surfaces, beyond either's noise
    assert flying.mean() > 0.8 and ((edge > 1.49) & (edge < 2.01)).all()
    assert (noise.azure(d, np.full((H, W, 3), 128, np.uint8), K, np.random.default_rng(1))[boundary] == 0).all()


def test_azure_holes_on_dark_surfaces_and_across_big_jumps():
    colour = np.full((H, W, 3), 128, np.uint8)
    colour[:, :40] = 8  # a dark strip
    d = _step()
    d[:, 280:] = 3.5  # a jump of 1.5 m
    out = noise.azure(d, colour, K, np.random.default_rng(2))
    assert (out[:, :40] == 0).all() and (out[:, 279:281] == 0).all() and (out[:, 45:95] > 0).all()


def test_incidence_of_a_tilted_plane_is_the_angle_to_its_normal():
    p, q, d = 0.8, -0.5, 1.5  # the plane p x + q y + z = d (camera frame): normal (p, q, 1)
    a = ((np.arange(W) - K[0, 2]) / K[0, 0])[None, :]
    b = ((np.arange(H) - K[1, 2]) / K[1, 1])[:, None]
    depth = (d / (p * a + q * b + 1)).astype(np.float32)  # z of the point on the ray z (a, b, 1)
    want = np.arccos((p * a + q * b + 1) / np.sqrt(p * p + q * q + 1) / np.sqrt(a * a + b * b + 1))
    got = noise.incidence(depth, K)
    assert np.abs(got - want)[1:-1, 1:-1].max() < 2e-3 and np.abs(got - want).max() < 0.02  # the border: a neighbour's
    depth[100, 150] = 0  # a hole: no angle at it or where it is a neighbour
    hole = noise.incidence(depth, K)
    assert (hole[[100, 99, 101, 100, 100], [150, 150, 150, 149, 151]] == np.float32(np.pi / 2)).all()
    assert hole[100, 152] == got[100, 152] and hole[99, 149] == got[99, 149]


def test_table_normals_have_the_standard_normals_moments():
    g = noise.normals(np.random.default_rng(5), (400_000,))
    assert g.dtype == np.float32 and abs(g.mean()) < 0.005 and g.std() == pytest.approx(1.0, abs=0.005)
    assert np.mean(np.abs(g) < 1) == pytest.approx(0.6827, abs=0.003)  # within one sigma, as N(0, 1)
    assert np.mean(g > 2) == pytest.approx(0.02275, abs=0.001) and np.abs(g).max() < 4.33  # the tails, cut at 4.32
    assert np.array_equal(g, noise.normals(np.random.default_rng(5), (400_000,)))


def _scene() -> np.ndarray:
    """A slanted floor, a box, a far wall strip and a hole: every branch of both models (160x120)."""
    h, w = 120, 160
    v, u = np.mgrid[0:h, 0:w]
    z = (1.2 + 0.01 * v).astype(np.float32)
    z[30:70, 40:90] = 0.9
    z[:, 130:] = 3.4
    z[:6] = 0
    z[40:80, 135:150] = 3.4 / 1.105  # on the wall, a step between 10% of its near and of its far side
    return z


def _windows(z: np.ndarray, r: int) -> tuple:
    """Nearest and farthest measured depth in each (2r + 1)^2 window, written out with numpy."""
    big = np.finfo(np.float32).max
    pad_n = np.pad(np.where(z > 0, z, big), r, constant_values=big)
    pad_f = np.pad(np.maximum(z, 0), r, constant_values=0)
    win = (2 * r + 1, 2 * r + 1)
    view = np.lib.stride_tricks.sliding_window_view
    return view(pad_n, win).min((2, 3)), view(pad_f, win).max((2, 3))


def _lateral(z: np.ndarray, n_u: np.ndarray, n_v: np.ndarray, sigma) -> np.ndarray:
    """z read at each pixel moved by (n_u, n_v) sigma pixels, nearest (ties up), clamped to the image."""
    h, w = z.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    x = np.clip(u + n_u * sigma, 0, w - 1)
    y = np.clip(v + n_v * sigma, 0, h - 1)
    return z[np.floor(y + 0.5).astype(int), np.floor(x + 0.5).astype(int)]


def test_the_kernels_equal_the_models_written_out_in_numpy():
    """The numba kernels (row loops split for vectorising) against the models' formulas in plain numpy,
    the same 16-bit uniforms: the same missing pixels and the same values but for float rounding. At 160x120
    the lateral shifts are a fraction of a pixel and the Kinect's disparity steps hide its axial noise, so
    the constants here make them show: 4x the lateral sigma (16x the Azure's), 1/512 disparity pixel, and
    a 5x5 edge window (a 3x3 one loses no more than the incidence angle does)."""
    z = _scene()
    h, w = z.shape
    Ks = intrinsics_matrix(175.0, 175.0, 79.5, 59.5)
    table = noise._normal_table()
    c, scale = dict(noise.KINECT_V1, lateral_px=(3.2, 0.14), disparity_step_px=1 / 512,
             edge_window_px_at_640=8), w / 640
    n = table[noise.uniform16(np.random.default_rng(4), (3, h, w)).astype(np.intp)]
    t = np.minimum(noise.incidence(z, Ks), np.radians(89.0))
    ratio = t / (np.pi / 2 - t)
    d = _lateral(z, n[0], n[1], (c["lateral_px"][0] + c["lateral_px"][1] * ratio) * scale)
    s0, s1, z0, s2 = c["axial_m"]
    d = d + n[2] * (s0 + s1 * (d - z0) ** 2 + s2 / np.sqrt(np.maximum(d, 1e-6)) * ratio ** 2)
    fb = c["baseline_m"] * c["ir_focal_px_at_640"] * scale
    k = np.floor(fb / c["disparity_step_px"] / np.maximum(d, 1e-6) + 0.5)
    col = np.where(z > 0, np.arange(w) - fb / np.where(z > 0, z, 1), np.inf)
    right_min = np.minimum.accumulate(col[:, ::-1], axis=1)[:, ::-1]  # least column at or right of u
    shadowed = (z > 0) & (np.pad(right_min[:, 1:], ((0, 0), (0, 1)), constant_values=np.inf) < col - 0.5)
    near, far = _windows(z, max(1, round(c["edge_window_px_at_640"] * scale)))
    lo, hi = (fb / c["disparity_step_px"] / r for r in c["range_m"][::-1])
    keep = ((z > 0) & ~shadowed & (far - near <= c["edge_step"] * near) & (d > 0) & (k >= lo) & (k <= hi)
            & (noise.incidence(z, Ks) <= np.radians(c["max_angle_deg"])))
    want = np.where(keep, fb / c["disparity_step_px"] / np.where(keep, k, 1), 0)
    got = noise.kinect_v1(z, Ks, np.random.default_rng(4), c)
    assert np.array_equal(noise.projector_shadow(z, Ks, c["baseline_m"], c["ir_focal_px_at_640"] * scale), shadowed)
    assert shadowed.sum() > 50 and (~keep & (z > 0)).sum() > 300 and keep.sum() > 0.7 * z.size  # all branches
    assert ((got > 0) != keep).mean() < 1e-3  # a disparity rounding tie at most
    both = (got > 0) & keep
    assert np.mean(np.isclose(got[both], want[both], rtol=1e-5)) > 0.999

    a, colour = dict(noise.AZURE, lateral_px=4.0), np.full((h, w, 3), 128, np.uint8)
    colour[:, 100:110] = 10  # a dark strip
    n = noise.uniform16(np.random.default_rng(6), (4, h, w))
    d = _lateral(z, table[n[0]], table[n[1]], a["lateral_px"] * scale)
    lit = d > 0
    s0, s1, z0 = a["axial_m"]
    d = d + table[n[2]] * (s0 + s1 * np.maximum(d - z0, 0))
    near, far = _windows(z, 1)
    span = far - near
    d = np.where(span > a["flying_span"] * near, near + (n[3] + 0.5) / 65536 * span, d)
    grey = colour.astype(int) @ np.array([299, 587, 114])
    keep = (z > 0) & lit & (span <= a["hole_span_m"]) & (grey >= 1000 * a["dark_grey"]) & (d > 0)
    got = noise.azure(z, colour, Ks, np.random.default_rng(6), a)
    assert np.array_equal(got > 0, keep) and keep.sum() > 0.7 * z.size and (~keep & (z > 0)).sum() > 300
    assert np.allclose(got[keep], d[keep], rtol=1e-5, atol=1e-6)


def test_noise_is_deterministic_per_stream():
    d = _step()
    a = noise.kinect_v1(d, K, noise.frame_rng(0, 3, 7))
    assert np.array_equal(a, noise.kinect_v1(d, K, noise.frame_rng(0, 3, 7)))
    assert not np.array_equal(a, noise.kinect_v1(d, K, noise.frame_rng(0, 3, 8)))
    assert noise.apply("none", d, None, K, None) is d
    with pytest.raises(ValueError, match="unknown depth noise"):
        noise.apply("kinect-v9", d, None, K, np.random.default_rng())


def test_render_with_noise_keeps_every_other_pass_and_the_same_bytes(tmp_path):
    from conftest import tree_digest
    from scenegen import format as fmt

    args = ["render", "--scenes", "1", "--frames", "3", "--width", "64", "--height", "48", "--no-progress"]
    for name, extra in (("clean", []), ("noisy", ["--depth-noise", "kinect-v1", "--keep-clean-depth"]),
                        ("again", ["--depth-noise", "kinect-v1", "--keep-clean-depth"])):
        proc = run_cli(*args, "--out", str(tmp_path / name), *extra)
        assert proc.returncode == 0, proc.stderr
    clean, noisy = tree_digest(tmp_path / "clean"), tree_digest(tmp_path / "noisy")
    assert noisy == tree_digest(tmp_path / "again")  # the same bytes run to run
    for path, digest in clean.items():
        if "/depth/" in path:
            assert noisy[path] != digest  # the depth pass is the noisy one ...
            assert noisy[path.replace("/depth/", f"/{fmt.CLEAN_DEPTH}/")] == digest  # ... the clean one beside it
        elif path.endswith(".png"):
            assert noisy[path] == digest, path  # colour, label, instance: the same
    header = fmt.read_json(tmp_path / "noisy" / "dataset.json")
    assert header["depth_noise"]["model"] == "kinect-v1" and header["depth_noise"]["constants"]["baseline_m"] == 0.075
    assert run_cli("validate", str(tmp_path / "noisy"), "--no-progress").returncode == 0
    bad = run_cli(*args, "--out", str(tmp_path / "x"), "--keep-clean-depth")
    assert bad.returncode == 2 and "give --depth-noise" in bad.stderr and not (tmp_path / "x").exists()


def test_the_noise_experiment_trains_on_both_and_tests_on_both(tmp_path):
    import json

    from conftest import run_bench

    data, out = tmp_path / "data", tmp_path / "results"
    proc = run_bench("run", "--preset", "smoke", "--experiment", "noise", "--data", str(data), "--out", str(out),
                     "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert f"{data}-kinect-v1: rendering the noisy twin" in proc.stdout
    results = json.loads((out / "results.json").read_text())
    nz = results["noise"]
    assert set(nz["mean_iou"]) == {"clean->clean", "clean->noisy", "noisy->noisy", "noisy->clean"}
    assert nz["mean_iou"]["clean->clean"]["fcn"] == results["cells"]["fcn-depth"]["eval"]["mean_iou"]
    for cell in ("fcn-depth-noisy", "darnn-depth-noisy"):  # trained on the twin, their own cells
        rec = json.loads((out / "cells" / f"{cell}-seed0.json").read_text())
        assert rec["eval"]["mean_iou"] == nz["mean_iou"]["noisy->noisy"][cell.split("-")[0]]
    assert {"margin-noisy-minus-clean", "fcn-noisy-test-clean-train", "darnn-noisy-train-on-noisy-test"} <= set(nz["comparisons"])
    c = nz["comparisons"]["clean->clean"]  # the contrast's point is the plain difference of the two mean IoUs
    assert c["value"] == pytest.approx(nz["mean_iou"]["clean->clean"]["darnn"] - nz["mean_iou"]["clean->clean"]["fcn"])
    assert set(next(iter(nz["kinfu"].values()))) >= {"ours_clean", "ours_noisy"}
    report = (out / "report.md").read_text()
    assert "## Sensor noise" in report and "trained noisy, tested clean" in report and (out / "noise.csv").is_file()


def test_noise_preview_writes_its_figure(tmp_path):
    proc = run_cli("noise-preview", "--out", str(tmp_path / "n.png"), "--width", "64", "--height", "48")
    assert proc.returncode == 0 and (tmp_path / "n.png").stat().st_size > 1000, proc.stderr
    bad = run_cli("noise-preview", "--out", str(tmp_path / "n.jpg"))
    assert bad.returncode == 2 and "must end in .png" in bad.stderr
