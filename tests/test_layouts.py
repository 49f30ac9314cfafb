"""Dataset layouts: every public layout written by `scenegen convert` from a tiny render and read back, the
checks each reader makes of its data, and the pure pieces (z-buffered cloud labels, TUM association and
pose interpolation, PLY, the resampling views) on known answers."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import run_cli
from scenegen import format as fmt
from scenegen.convert import convert, partial_dir
from scenegen.dataset import IGNORE, DatasetError, validate
from scenegen.geometry import intrinsics_matrix
from scenegen.layouts import LAYOUT_NAMES, DataSpec, detect, open_dataset, ply
from scenegen.layouts import cloud, tum
from scenegen.layouts.views import FrameStep, Resized, SwappedSplits


@pytest.fixture(autouse=True)
def _label_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SCENEGEN_CACHE", str(tmp_path / "cache"))  # no test reads another's cached labels


@pytest.fixture(scope="module")
def native(tmp_path_factory):
    """2 scenes (train, test) x 5 frames at 64x48, rendered."""
    out = tmp_path_factory.mktemp("layouts") / "native"
    proc = run_cli("render", "--scenes", "2", "--frames", "5", "--width", "64", "--height", "48", "--no-progress",
                   "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def _convert(src, out, to, **spec):
    convert(DataSpec(str(src), **spec), out, to, progress=False)
    return out


def _same_frames(a, b, depth_atol=0.0, labels=True):
    """Two datasets hold the same videos: colour, depth, poses (1e-6), K, splits; labels where asked."""
    assert np.array_equal(a.K, b.K) and (a.width, a.height) == (b.width, b.height)
    assert a.splits == b.splits
    for name in a.scene_names():
        sa, sb = a.scene(name), b.scene(name)
        assert len(sa) == len(sb)
        np.testing.assert_allclose(sb.poses, sa.poses, atol=1e-6)
        for i in range(len(sa)):
            fa, fb = sa.frame(i), sb.frame(i)
            assert np.array_equal(fa.color, fb.color)
            np.testing.assert_allclose(fb.depth, fa.depth, atol=depth_atol + 1e-7)
            if labels:
                assert np.array_equal(fa.label, fb.label)


@pytest.mark.parametrize("to", ["native", "darnn-shapenet-scene", "darnn-rgbd-scene"])
def test_lossless_layouts_round_trip(native, tmp_path, to):
    out = _convert(native, tmp_path / to, to)
    assert detect(out) == to
    _same_frames(open_dataset(native), open_dataset(out))
    assert validate(out).ok


def test_rgbd_scenes_v2_round_trip_labels_through_its_cloud(native, tmp_path):
    out = _convert(native, tmp_path / "v2", "rgbd-scenes-v2")
    assert detect(out) == "rgbd-scenes-v2" and (out / "pc" / "0000.ply").is_file()
    a, b = open_dataset(native), open_dataset(out)
    _same_frames(a, b, labels=False)  # scene_0000 keeps its name: imgs/scene_0000, pc/0000.*
    for name in a.scene_names():
        for i in range(len(a.scene(name))):
            truth, back = a.scene(name).label(i), b.scene(name).label(i)
            seen = a.scene(name).depth(i) > 0
            assert np.all(back[~seen] == IGNORE)  # no depth: no label
            assert (back[seen] == truth[seen]).mean() > 0.9  # the cloud's labels, at its resolution
    assert b.scene("scene_0000").check["depth_scale"] == 10000  # found from the data, not assumed
    report = validate(out)
    assert report.ok and any("w x y z camera-to-world" in n for n in report.notes)


def test_v2_cloud_voxel_option_coarser_cloud_same_frames(native, tmp_path):
    """``scenegen convert --cloud-voxel``: a 2 cm cloud has fewer points than the default 5 mm one, is
    recorded in scenegen.json, and still labels the frames it came from; the option refuses other targets
    and bad sizes on one line, writing nothing."""
    proc = run_cli("convert", str(native), str(tmp_path / "v2c"), "--to", "rgbd-scenes-v2", "--cloud-voxel", "0.02",
                   "--no-progress")
    assert proc.returncode == 0, proc.stderr
    fine, coarse = open_dataset(_convert(native, tmp_path / "v2", "rgbd-scenes-v2")), open_dataset(tmp_path / "v2c")
    a = open_dataset(native)
    n_fine, n_coarse = (len(d.scene("scene_0000").cloud()[0]) for d in (fine, coarse))
    assert n_coarse < 0.5 * n_fine
    assert fmt.read_json(tmp_path / "v2c" / "scenegen.json")["cloud_voxel"] == 0.02
    truth, back = a.scene("scene_0000").label(0), coarse.scene("scene_0000").label(0)
    seen = back != IGNORE
    assert seen.mean() > 0.5 and (back[seen] == truth[seen]).mean() > 0.8
    for args in (["--to", "native", "--cloud-voxel", "0.01"], ["--to", "rgbd-scenes-v2", "--cloud-voxel", "0"]):
        bad = run_cli("convert", str(native), str(tmp_path / "bad"), *args, "--no-progress")
        assert bad.returncode == 2 and "--cloud-voxel" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "bad").exists()
    # the library call: an option the target's writer does not take is named, before anything is written
    with pytest.raises(DatasetError, match="native takes no option cloud_voxel"):
        convert(DataSpec(str(native)), tmp_path / "bad", "native", progress=False, options={"cloud_voxel": 0.01})
    with pytest.raises(DatasetError, match="its options: cloud_voxel"):
        convert(DataSpec(str(native)), tmp_path / "bad", "rgbd-scenes-v2", progress=False, options={"voxel": 0.01})
    assert not (tmp_path / "bad").exists()


def test_cloud_cells_give_the_labels_of_the_whole_cloud(native, tmp_path):
    """Labelling a frame from the cubes in its view gives the labels of projecting the whole cloud, for a
    camera inside the cloud, one outside it looking in, and one looking away (nothing in view)."""
    ds = open_dataset(_convert(native, tmp_path / "v2", "rgbd-scenes-v2"))
    scene = ds.scene("scene_0000")
    pts, labels, spacing = scene.cloud()
    cells = cloud.CloudCells(pts, size=0.05)
    depth = scene.depth(0)
    turned = scene.poses[0] @ np.diag([-1.0, 1.0, -1.0, 1.0])  # about the camera's y axis by 180 degrees
    inside = scene.poses[0].copy()
    inside[:3, 3] = pts.mean(0)
    for pose in (scene.poses[0], inside, turned):
        whole = cloud.frame_labels(pts, labels, pose, ds.K, depth, spacing)
        assert np.array_equal(cloud.frame_labels(pts, labels, pose, ds.K, depth, spacing, cells), whole)
    assert len(cells.in_view(turned, ds.K, ds.height, ds.width, cloud.MAX_SPLAT + 1)) < 0.05 * len(pts)
    assert (cloud.frame_labels(pts, labels, scene.poses[0], ds.K, depth, spacing, cells) != IGNORE).mean() > 0.5


def test_tum_round_trip_without_labels(native, tmp_path):
    out = _convert(native, tmp_path / "tum", "tum")
    a = open_dataset(native)
    for name in a.scene_names():  # one sequence folder per scene, named after it
        b = open_dataset(out / name)
        assert b.layout == "tum" and b.scene_names() == [name] and not b.has_labels
        sa, sb = a.scene(name), b.scene(name)
        np.testing.assert_allclose(sb.poses, sa.poses, atol=1e-6)
        np.testing.assert_allclose(sb.stamps, np.arange(len(sa)) / 30.0, atol=1e-6)
        for i in range(len(sa)):
            assert np.array_equal(sa.color(i), sb.color(i))
            np.testing.assert_allclose(sb.depth(i), sa.depth(i), atol=1 / 5000)  # 0.2 mm steps
        with pytest.raises(DatasetError, match="no labels"):
            sb.label(0)


def test_chain_native_v2_native_authors_native(native, tmp_path):
    v2 = _convert(native, tmp_path / "v2", "rgbd-scenes-v2")
    n1 = _convert(v2, tmp_path / "n1", "native")
    sn = _convert(n1, tmp_path / "sn", "darnn-shapenet-scene")
    n2 = _convert(sn, tmp_path / "n2", "native")
    a, b1, b2 = open_dataset(native), open_dataset(n1), open_dataset(n2)
    _same_frames(a, b2, labels=False)
    _same_frames(b1, b2)  # after v2 the labels are the cloud's, then kept exactly
    assert [(c["id"], c["name"], c["color"]) for c in b2.classes] == [(c["id"], c["name"], c["color"]) for c in a.classes]
    assert b2.scene_names() == a.scene_names()
    assert b2.source["layout"] == "darnn-shapenet-scene"  # a record of where it came from
    assert b2.source["converted"]["from"]["path"] == str(sn)


def test_convert_refuses_and_loses_nothing(native, tmp_path):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        _convert(native, busy, "native")
    assert (busy / "keep.txt").read_text() == "mine"
    tum_dir = _convert(native, tmp_path / "tum", "tum")
    with pytest.raises(DatasetError, match="needs labels"):
        _convert(tum_dir / "scene_0000", tmp_path / "v2", "rgbd-scenes-v2")
    assert not (tmp_path / "v2").exists()


def test_convert_resumes_after_an_interruption(native, tmp_path, monkeypatch):
    from scenegen.layouts import native as native_layout

    real, calls = native_layout.write_scene, []

    def flaky(ds, scene, out, progress=False):
        calls.append(scene.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(ds, scene, out, progress)

    monkeypatch.setattr(native_layout, "write_scene", flaky)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        _convert(native, out, "native")
    assert not out.exists() and (partial_dir(out) / ".convert.json").is_file()
    summary = convert(DataSpec(str(native)), out, "native", progress=False)
    assert summary.resumed == 1 and calls == ["scene_0000", "scene_0001", "scene_0001"]
    _same_frames(open_dataset(native), open_dataset(out))
    assert not partial_dir(out).exists()


# -- what the RGB-D Scenes v2 reader checks against its clouds --

def _rewrite_poses(root, fn):
    for p in (root / "pc").glob("*.pose"):
        rows = np.loadtxt(p, ndmin=2)
        p.write_text("".join(" ".join(f"{v:.9f}" for v in r) + "\n" for r in fn(rows)))


def test_v2_refuses_poses_in_another_quaternion_order(native, tmp_path):
    v2 = _convert(native, tmp_path / "v2", "rgbd-scenes-v2")
    _rewrite_poses(v2, lambda r: np.concatenate([r[:, [1, 2, 3, 0]], r[:, 4:]], 1))  # w x y z -> x y z w
    with pytest.raises(DatasetError, match="fits its cloud as x y z w camera-to-world"):
        open_dataset(v2).scene("scene_0000")


def test_v2_refuses_inverted_poses(native, tmp_path):
    from scenegen.layouts.common import poses_from_quaternions, quaternion_rows

    v2 = _convert(native, tmp_path / "v2", "rgbd-scenes-v2")

    def invert(rows):
        inv = np.linalg.inv(poses_from_quaternions(rows, "wxyz", q_first=True))
        return np.concatenate([quaternion_rows(inv, "wxyz"), inv[:, :3, 3]], 1)

    _rewrite_poses(v2, invert)
    with pytest.raises(DatasetError, match="world-to-camera"):
        open_dataset(v2).scene("scene_0001")


def test_v2_depth_scale_found_refused_or_asked_for(native, tmp_path):
    v2 = _convert(native, tmp_path / "v2", "rgbd-scenes-v2")
    with pytest.raises(DatasetError, match="--depth-scale 1000 contradicts the data: depth meets the cloud at 10000"):
        open_dataset(v2, depth_scale=1000).scene("scene_0000")
    for p in (v2 / "imgs").rglob("*-depth.png"):  # depth now in units of 1/4000 m: neither reader's unit
        d = fmt.read_png(p).astype(np.float64)
        fmt.write_png(p, np.rint(d * 0.4).astype(np.uint16))
    with pytest.raises(DatasetError, match="under no depth scale .* give --depth-scale"):
        open_dataset(v2).scene("scene_0000")
    scene = open_dataset(v2, depth_scale=4000).scene("scene_0000")
    assert scene.check["depth_scale"] == 4000 and scene.check["fit"] > 0.8


def test_v2_intrinsics_from_the_option_and_what_fits(native, tmp_path):
    v2 = _convert(native, tmp_path / "v2", "rgbd-scenes-v2")
    (v2 / "scenegen.json").unlink()  # as the public release: no side file, the Kinect default intrinsics
    with pytest.raises(DatasetError, match="check --intrinsics"):
        open_dataset(v2).scene("scene_0000")  # 570.3 on a 64x48 render: the cloud meets nothing
    ds = open_dataset(v2, intrinsics="70,70,32,24")
    assert ds.source["intrinsics_from"] == "--intrinsics"
    report = validate(v2, intrinsics="70,70,32,24")
    assert any("intrinsics fit 70,70,32,24" in n and "570.3,570.3,320,240 0%" in n for n in report.notes)


def test_v2_bad_pose_and_label_files(native, tmp_path):
    v2 = _convert(native, tmp_path / "v2", "rgbd-scenes-v2")
    pose = v2 / "pc" / "0000.pose"
    lines = pose.read_text().splitlines()
    pose.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(DatasetError, match="0000.pose has 4 lines of 7 numbers for 5 frames"):
        open_dataset(v2).scene("scene_0000")
    label = v2 / "pc" / "0001.label"
    values = label.read_text().split()
    label.write_text("\n".join(values[:-1]) + "\n")
    with pytest.raises(DatasetError, match="0001.label: first line says .* labels, and 0001.ply has"):
        open_dataset(v2).scene("scene_0001")


def test_cloud_labels_known_answer():
    """A wall at z = 2 m labelled 1 on the left and 2 on the right, a box at z = 1 m labelled 3 in front of it:
    the z-buffer keeps the box; a pixel without depth, and one whose depth no cloud point meets, get IGNORE."""
    K = intrinsics_matrix(50.0, 50.0, 19.5, 14.5)
    h, w = 30, 40
    xs, ys = np.meshgrid(np.linspace(-1.0, 1.0, 201), np.linspace(-0.8, 0.8, 161))
    wall = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 2.0)], 1)
    bx, by = np.meshgrid(np.linspace(-0.1, 0.1, 41), np.linspace(-0.1, 0.1, 41))
    box = np.stack([bx.ravel(), by.ravel(), np.full(bx.size, 1.0)], 1)
    pts = np.concatenate([wall, box])
    labels = np.concatenate([np.where(wall[:, 0] < 0, 1, 2), np.full(len(box), 3)])
    v, u = np.mgrid[0:h, 0:w]
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]  # rays with z = 1
    in_box = (np.abs(x) < 0.1) & (np.abs(y) < 0.1)
    depth = np.where(in_box, 1.0, 2.0).astype(np.float32)
    depth[0, 0] = 0.0  # no measurement
    depth[h - 1, w - 1] = 1.5  # something the cloud does not hold
    out = cloud.frame_labels(pts, labels, np.eye(4), K, depth, cloud.cloud_spacing(pts))
    expect = np.where(in_box, 3, np.where(x < 0, 1, 2))
    expect[0, 0] = expect[h - 1, w - 1] = IGNORE
    # a pixel on the box's outline or the wall's seam may see either side (or, where the z-buffer's front
    # surface is not the measured one, nothing): it is never given a third class
    edge = (np.abs(np.abs(x) - 0.1) < 0.025) & (np.abs(y) < 0.125) | (np.abs(np.abs(y) - 0.1) < 0.025) & (np.abs(x) < 0.125)
    edge |= np.abs(x) < 0.015
    assert np.array_equal(out[~edge], expect[~edge])
    box_edge = edge & (np.abs(x) > 0.015)
    ok = (out == expect) | (out == IGNORE) | (box_edge & (out == 3)) | (box_edge & (out == np.where(x < 0, 1, 2)))
    ok |= edge & ~box_edge & np.isin(out, (1, 2))
    assert ok.all() and (~edge).sum() > 0.8 * h * w
    spacing = cloud.cloud_spacing(pts)
    assert cloud.fit_fraction(pts, np.eye(4), K, depth, spacing) > 0.95  # all but edges and the stranger
    assert cloud.fit_fraction(pts, np.eye(4), K, depth * 10, spacing) == 0.0  # a wrong depth unit meets nothing


def test_a_cloud_fused_from_noisy_depth_meets_the_measured_surface_not_its_front():
    """A Kinect-like shell: the wall at 3 m spread over +-6 cm (as voxels of noisy back-projected depth are).
    Its front-most point lies 6 cm before the measured wall, beyond the 4 cm tolerance; the point of the
    front band nearest the measured depth agrees. A surface measured far behind the cloud's front (the
    cloud says something stands before it) stays unlabelled rather than taking a point from the back."""
    K = np.array([[50.0, 0, 19.5], [0, 50.0, 14.5], [0, 0, 1]])
    h, w = 30, 40
    rng = np.random.default_rng(0)
    n = 120_000
    shell = np.stack([rng.uniform(-1.6, 1.6, n), rng.uniform(-1.2, 1.2, n), 3.0 + rng.uniform(-0.06, 0.06, n)], 1)
    behind = np.stack([rng.uniform(-1.6, 1.6, n), rng.uniform(-1.2, 1.2, n), np.full(n, 3.6)], 1)
    pts, labels = np.concatenate([shell, behind]), np.concatenate([np.full(n, 1), np.full(n, 2)])
    depth = np.full((h, w), 3.0, np.float32)
    spacing = cloud.cloud_spacing(shell)
    out = cloud.frame_labels(pts, labels, np.eye(4), K, depth, spacing)
    assert (out == 1).mean() > 0.97
    assert cloud.fit_fraction(pts, np.eye(4), K, depth, spacing) > 0.97
    zb, _ = cloud.zbuffer(pts, labels, K, h, w, spacing)  # without the frame: the front-most point
    assert np.median(zb) < 2.945  # the front of the shell, 5.5+ cm before the wall: outside the tolerance
    depth[:, :20] = 3.6  # the left half measured at the back surface
    out = cloud.frame_labels(pts, labels, np.eye(4), K, depth, spacing)
    assert (out[:, :20] == IGNORE).mean() > 0.97 and (out[:, 20:] == 1).mean() > 0.97


def _zbuffer_by_pixel(cam, values, K, h, w, spacing, measured):
    """zbuffer's rule written pixel by pixel: every point whose footprint covers the pixel, the front band,
    the one nearest the measured depth (the nearest point where none is measured), ties to the nearer
    point, then to the lower index."""
    cover = [[[] for _ in range(w)] for _ in range(h)]
    for i, (x, y, z) in enumerate(cam):
        if z <= 1e-6:
            continue
        u, v = int(np.rint(x / z * K[0, 0] + K[0, 2])), int(np.rint(y / z * K[1, 1] + K[1, 2]))
        r = int(np.clip(np.rint(0.5 * K[0, 0] * spacing / z), 0, cloud.MAX_SPLAT))
        for uu in range(u - r, u + r + 1):
            for vv in range(v - r, v + r + 1):
                if 0 <= uu < w and 0 <= vv < h:
                    cover[vv][uu].append((z, i))
    depth, out = np.full((h, w), np.inf, np.float32), np.full((h, w), -1, np.int64)
    for vv in range(h):
        for uu in range(w):
            if not cover[vv][uu]:
                continue
            front = min(z for z, _ in cover[vv][uu])
            m = float(measured[vv, uu])
            band = [(z, i) for z, i in cover[vv][uu] if z <= front + 2 * cloud.depth_tolerance(front)]
            z, i = min(band, key=lambda e: (abs(e[0] - m) if m > 0 else e[0] - front, e[0], e[1]))
            depth[vv, uu], out[vv, uu] = z, values[i]
    return depth, out


def test_zbuffer_matches_its_rule_pixel_by_pixel():
    """The scatter-minimum z-buffer against the rule spelled out per pixel, on a cloud with footprints of
    every radius, points behind the camera and outside the image, exact depth ties (a plane facing the
    camera, labels alternating) and pixels with and without a measured depth."""
    K = np.array([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]])
    h, w = 24, 32
    rng = np.random.default_rng(3)
    scattered = np.stack([rng.uniform(-1.5, 1.5, 600), rng.uniform(-1.2, 1.2, 600), rng.uniform(-0.5, 3.0, 600)], 1)
    gx, gy = np.meshgrid(np.linspace(-0.6, 0.6, 25), np.linspace(-0.4, 0.4, 17))
    plane = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 1.5)], 1)  # equal depths: ties by index
    cam = np.concatenate([scattered, plane, plane[::-1]])
    values = np.arange(len(cam)) % 5
    measured = rng.uniform(0.5, 3.0, (h, w)).astype(np.float32)
    measured[rng.random((h, w)) < 0.3] = 0.0
    spacing = 0.05  # radii 0 to MAX_SPLAT over these depths
    radii = np.clip(np.rint(0.5 * K[0, 0] * spacing / cam[cam[:, 2] > 1e-6, 2]), 0, cloud.MAX_SPLAT)
    assert set(radii.astype(int)) == set(range(cloud.MAX_SPLAT + 1))
    for m in (measured, None):
        depth, out = cloud.zbuffer(cam, values, K, h, w, spacing, measured=m)
        want_depth, want = _zbuffer_by_pixel(cam, values, K, h, w, spacing, np.zeros((h, w)) if m is None else m)
        assert np.array_equal(out, want) and np.array_equal(depth, want_depth)
        assert (out >= 0).mean() > 0.5
    assert cloud.zbuffer(cam[:0], values[:0], K, h, w, spacing)[1].max() == -1  # no points: nothing
def test_cloud_fuser_known_answer(monkeypatch):
    """Four frames of a wall at z = 1 m seen straight on, three labelling it 1 in red 100, one labelling it 2
    in red 200: each 5 cm voxel's point is the mean of its pixels, its colour their mean and its label the
    most frequent; IGNORE pixels and pixels without depth add nothing; merging in parts (as long videos do)
    gives the same cloud as merging once."""
    K = np.array([[10.0, 0, 1.5], [0, 10.0, 1.5], [0, 0, 1]])  # 4x4 pixels: x, y = (u - 1.5) / 10 at z = 1
    depth = np.ones((4, 4), np.float32)
    depth[0, 0] = 0.0
    colour = np.zeros((4, 4, 3), np.uint8)
    colour[..., 0] = 100
    lab1, lab2 = np.ones((4, 4), np.uint8), np.full((4, 4), 2, np.uint8)
    lab1[3, 3] = IGNORE

    def fuse(merge_rows):
        monkeypatch.setattr(cloud.CloudFuser, "MERGE_ROWS", merge_rows)
        f = cloud.CloudFuser(0.05, 3)
        for lab, red in ((lab1, 100), (lab1, 100), (lab1, 100), (lab2, 200)):
            colour[..., 0] = red
            f.add(depth, colour, lab, np.eye(4), K)
        return f.result()

    pts, cols, labels = fuse(10**9)
    # pixel centres x = -0.15, -0.05, 0.05, 0.15 fall in voxels [-0.2,-0.15), [-0.1,-0.05), [0.05, 0.1), [0.15, 0.2)
    # (floor(-0.15 / 0.05) = -3 etc.): one pixel per voxel column and row, so 16 voxels less the one without depth
    assert len(pts) == 15
    assert np.allclose(np.sort(np.unique(np.round(pts[:, 0], 6))), [-0.15, -0.05, 0.05, 0.15])
    assert np.allclose(pts[:, 2], 1.0)
    corner = np.isclose(pts[:, 0], 0.15) & np.isclose(pts[:, 1], 0.15)  # pixel (3, 3): IGNORE in frame 1
    assert labels[corner].tolist() == [2] and cols[corner, 0].tolist() == [200]
    assert set(labels[~corner].tolist()) == {1}
    assert np.all(cols[~corner, 0] == 125)  # (3 x 100 + 200) / 4
    merged = fuse(20)  # a merge after every frame or two
    order_a, order_b = np.lexsort(pts.T), np.lexsort(merged[0].T)
    for a, b in zip((pts, cols, labels), merged):
        assert np.array_equal(a[order_a], b[order_b])


def test_cloud_fuser_merges_a_growing_cloud_a_logarithmic_number_of_times(monkeypatch):
    """A video whose cloud outgrows MERGE_ROWS (a room): merged when the parts reach twice the merged cloud,
    not on every frame once the cloud alone passes the bar (which made a 150-frame room 6x slower)."""
    monkeypatch.setattr(cloud.CloudFuser, "MERGE_ROWS", 100)
    merges = []
    real = cloud.CloudFuser._merge
    monkeypatch.setattr(cloud.CloudFuser, "_merge", lambda self: (merges.append(1), real(self)))
    K = np.array([[10.0, 0, 1.5], [0, 10.0, 1.5], [0, 0, 1]])
    f = cloud.CloudFuser(0.05, 2)
    for i in range(200):  # 16 new voxels a frame: the wall moves 1 m sideways each frame
        pose = np.eye(4)
        pose[0, 3] = float(i)
        f.add(np.ones((4, 4), np.float32), np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.uint8), pose, K)
    assert len(merges) <= 8  # 100 rows, then doublings to 3200 rows
    assert len(f.result()[0]) == 200 * 16


# -- TUM RGB-D --

def test_tum_association_greedy_with_jitter_and_an_unmatched_frame():
    rng = np.random.default_rng(0)
    rgb = np.arange(10) / 30.0
    depth = rgb + rng.uniform(-0.008, 0.008, 10)
    depth = np.delete(depth, 4)  # frame 4's depth is missing: it does not associate
    depth = np.append(depth, 10.0)  # and a depth stamp far from every colour stamp
    pairs = tum.associate(list(rgb), list(depth))
    assert [i for i, _ in pairs] == [0, 1, 2, 3, 5, 6, 7, 8, 9]
    assert all(abs(rgb[i] - depth[j]) < 0.02 for i, j in pairs)
    # greedy by smallest difference: a stamp between two candidates goes to the nearer one, each used once
    assert tum.associate([0.0, 0.012], [0.011]) == [(1, 0)]


def test_tum_interpolation_known_answer():
    a, b = np.eye(4), np.eye(4)
    b[:3, :3] = Rotation.from_rotvec([0, 0, np.pi / 2]).as_matrix()
    b[:3, 3] = [1.0, 2.0, 0.0]
    out = tum.interpolate_poses(np.array([1.0, 1.05, 5.0]), np.stack([a, b, b]), np.array([0.5, 1.0, 1.025, 3.0]))
    assert np.isnan(out[0]).all() and np.isnan(out[3]).all()  # before the first stamp; across a 4 s gap
    np.testing.assert_allclose(out[1], a)
    np.testing.assert_allclose(out[2, :3, 3], [0.5, 1.0, 0.0])
    np.testing.assert_allclose(Rotation.from_matrix(out[2, :3, :3]).as_rotvec(), [0, 0, np.pi / 4], atol=1e-9)


def _tum_folder(root, n_gt=None, stamps_depth=None):
    """A TUM sequence by hand: 4 frames, 30 frames/s, depth 1 m, ground truth at 100 Hz."""
    root.mkdir(parents=True)
    (root / "rgb").mkdir()
    (root / "depth").mkdir()
    rgb_lines, depth_lines = [], []
    stamps = 100.0 + np.arange(4) / 30.0
    for k, t in enumerate(stamps):
        fmt.write_png(root / "rgb" / f"{t:.6f}.png", np.full((12, 16, 3), 40 * k, np.uint8))
        fmt.write_png(root / "depth" / f"{t:.6f}.png", np.full((12, 16), 5000, np.uint16))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        td = t + 0.004 if stamps_depth is None else stamps_depth[k]
        depth_lines.append(f"{td:.6f} depth/{t:.6f}.png")
    (root / "rgb.txt").write_text("# color images\n# timestamp filename\n" + "\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("# depth maps\n" + "\n".join(depth_lines) + "\n")
    gt_t = 99.9 + np.arange(n_gt if n_gt is not None else 40) / 100.0
    (root / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "".join(
        f"{t:.4f} {0.1 * (t - 100):.6f} 0 0 0 0 0 1\n" for t in gt_t))
    return root


def test_tum_reads_in_place(tmp_path):
    ds = open_dataset(_tum_folder(tmp_path / "rgbd_dataset_freiburg2_xyz"))
    assert ds.layout == "tum" and ds.scene_names() == ["rgbd_dataset_freiburg2_xyz"]
    np.testing.assert_allclose(ds.K, intrinsics_matrix(520.9, 521.0, 325.1, 249.7))  # fr2, by the folder's name
    scene = ds.scene(ds.scene_names()[0])
    assert len(scene) == 4 and np.allclose(scene.depth(0), 1.0)
    np.testing.assert_allclose(scene.poses[:, 0, 3], 0.1 * np.arange(4) / 30.0, atol=1e-6)  # interpolated
    with pytest.raises(DatasetError, match="cannot tell the camera .* --intrinsics"):
        open_dataset(_tum_folder(tmp_path / "my_sequence"))
    assert open_dataset(tmp_path / "my_sequence", intrinsics="525,525,319.5,239.5").K[0, 0] == 525


def test_tum_bad_input(tmp_path):
    with pytest.raises(DatasetError, match="groundtruth.txt has 3 poses for 4 frames"):
        open_dataset(_tum_folder(tmp_path / "fr1_short", n_gt=3))
    with pytest.raises(DatasetError, match="no frame associates"):
        open_dataset(_tum_folder(tmp_path / "fr1_apart", stamps_depth=[200, 201, 202, 203]))


# -- the authors' layouts --

def test_darnn_colour_coded_labels_and_missing_keys(native, tmp_path):
    import scipy.io

    out = _convert(native, tmp_path / "sn", "darnn-shapenet-scene")
    ds = open_dataset(out)
    lab = ds.scene("scene_0000").label(2)
    palette = np.asarray([c["color"] for c in ds.classes], np.uint8)
    fmt.write_png(out / "data" / "scene_0000" / "0002_label.png", palette[lab])  # the colour-coded form
    assert np.array_equal(open_dataset(out).scene("scene_0000").label(2), lab)
    bad = palette[lab].copy()
    bad[0, 0] = (1, 2, 3)
    fmt.write_png(out / "data" / "scene_0000" / "0002_label.png", bad)
    with pytest.raises(DatasetError, match=r"0002_label.png: label colour \(1, 2, 3\) is no class's colour"):
        open_dataset(out).scene("scene_0000").label(2)
    meta = out / "data" / "scene_0001" / "0003_meta.mat"
    scipy.io.savemat(str(meta), {"intrinsic_matrix": ds.K})
    with pytest.raises(DatasetError, match="0003_meta.mat lacks factor_depth, rotation_translation_matrix"):
        open_dataset(out).scene("scene_0001").poses


def test_no_known_layout_names_them_all(tmp_path):
    (tmp_path / "stuff.txt").write_text("x")
    with pytest.raises(DatasetError) as e:
        open_dataset(tmp_path)
    for name in LAYOUT_NAMES:
        assert name in str(e.value)
    with pytest.raises(DatasetError, match="native carries its own intrinsics"):
        open_dataset(tmp_path, format="native", intrinsics="1,1,0,0")


# -- pure pieces --

def test_ply_round_trip_binary_and_ascii(tmp_path):
    rng = np.random.default_rng(3)
    xyz = rng.normal(size=(50, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    ply.write_vertices(tmp_path / "b.ply", {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "diffuse_red": rgb[:, 0],
                                            "diffuse_green": rgb[:, 1], "diffuse_blue": rgb[:, 2]})
    back = ply.read_vertices(tmp_path / "b.ply")
    assert np.array_equal(back["x"], xyz[:, 0]) and np.array_equal(back["diffuse_blue"], rgb[:, 2])
    text = "ply\nformat ascii 1.0\ncomment by hand\nelement vertex 2\nproperty float x\nproperty float y\n" \
           "property float z\nproperty uchar diffuse_red\nend_header\n0.5 1 2 7\n-1 0 3.25 255\n"
    (tmp_path / "a.ply").write_text(text)
    a = ply.read_vertices(tmp_path / "a.ply")
    assert a["z"].tolist() == [2.0, 3.25] and a["diffuse_red"].tolist() == [7, 255]
    (tmp_path / "t.ply").write_bytes((tmp_path / "b.ply").read_bytes()[:-10])
    with pytest.raises(DatasetError, match="truncated"):
        ply.read_vertices(tmp_path / "t.ply")


def test_views_resize_step_and_swap(native):
    ds = open_dataset(native)
    small = Resized(ds, 32, 24)
    s, f = ds.scene("scene_0000"), small.scene("scene_0000")
    d_full, d_small = s.depth(1), f.depth(1)
    # each output pixel's depth is its centre's source pixel's, and back-projects to the same point with the
    # scaled K as that source pixel does with the full K
    v, u = 7, 11
    src_u, src_v = int((u + 0.5) * 2), int((v + 0.5) * 2)
    assert d_small[v, u] == d_full[src_v, src_u]
    ray_small = ((u - small.K[0, 2]) / small.K[0, 0], (v - small.K[1, 2]) / small.K[1, 1])
    ray_full = ((src_u - 0.5 - ds.K[0, 2]) / ds.K[0, 0], (src_v - 0.5 - ds.K[1, 2]) / ds.K[1, 1])
    np.testing.assert_allclose(ray_small, ray_full)  # the output pixel's centre is the source 2x2 block's centre
    assert f.color(1).shape == (24, 32, 3) and f.label(1).shape == (24, 32)
    step = FrameStep(ds, 2).scene("scene_0001")
    assert len(step) == 3 and np.array_equal(step.depth(2), ds.scene("scene_0001").depth(4))
    np.testing.assert_array_equal(step.poses, ds.scene("scene_0001").poses[::2])
    swapped = SwappedSplits(ds)
    assert swapped.splits["train"] == ds.splits["test"] and swapped.scene("scene_0001").split == "train"
    spec = DataSpec(str(native), size=(32, 24), frame_step=2, swap_splits=True)
    assert DataSpec.from_dict(spec.to_dict()) == spec
    viewed = open_dataset(spec)
    assert (viewed.width, viewed.height) == (32, 24) and viewed.splits["test"] == ds.splits["train"]
