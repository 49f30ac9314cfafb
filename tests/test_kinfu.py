"""KinectFusion and label fusion on analytic shapes and real (small) scenegen renders."""
import functools
import json

import numpy as np
import pytest
import torch

from conftest import run_bench, run_cli
from darnn.kinfu import KinectFusion, KinFuConfig, TSDFVolume, VolumeConfig, raycast, track
from darnn.kinfu.preprocess import bilateral_filter, normal_map, pyramid, vertex_map
from darnn.system import fuse_scene
from darnn.kinfu.trajectory import ate, horn_alignment, read_tum, rpe, write_tum
from darnn.association import association_quality
from scenegen.layouts import DataSpec, open_dataset
from scenegen.errors import UserError
from scenegen.geometry import intrinsics_matrix, look_at

W, H = 96, 72
K = intrinsics_matrix(90.0, 90.0, 47.5, 35.5)


def sphere_depth(pose, centre, radius):
    """Analytic depth (H, W) of a sphere seen from ``pose`` (camera to world, OpenCV axes)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ pose[:3, :3].T
    oc = pose[:3, 3] - centre
    a = (rays ** 2).sum(-1)
    b = 2 * rays @ oc
    disc = b ** 2 - 4 * a * (oc @ oc - radius ** 2)
    s = (-b - np.sqrt(np.clip(disc, 0, None))) / (2 * a)  # parameter along rays with z = 1: the depth
    return np.where(disc > 0, s, 0.0).astype(np.float32)


def crossings(vol: TSDFVolume) -> np.ndarray:
    """World points where the TSDF changes sign between observed neighbours along x, y and z."""
    t, w = vol.tsdf.numpy(), vol.weight.numpy() > 0
    pts = []
    for axis in range(3):  # array axes z, y, x
        a, b = np.take(t, range(t.shape[axis] - 1), axis), np.take(t, range(1, t.shape[axis]), axis)
        ok = np.take(w, range(t.shape[axis] - 1), axis) & np.take(w, range(1, t.shape[axis]), axis)
        ok &= (a > 0) & (b <= 0) | (a <= 0) & (b > 0)
        idx = np.argwhere(ok).astype(np.float64)
        frac = a[ok] / (a[ok] - b[ok])
        idx[:, axis] += frac
        pts.append(vol.origin.numpy() + vol.cfg.voxel_size * idx[:, ::-1])
    return np.concatenate(pts)


def test_tsdf_of_a_sphere_and_a_plane_has_its_zero_crossing_within_half_a_voxel():
    vs = 0.01
    centre, radius = np.array([0.0, 0.0, 0.0]), 0.25
    vol = TSDFVolume(VolumeConfig(voxel_size=vs, dims=(64, 64, 64)), -0.315 * np.ones(3))
    for az in np.radians(np.arange(0, 360, 45)):
        pose = look_at(np.array([np.cos(az), np.sin(az), 0.5]) * 1.2, centre)
        vol.integrate(torch.from_numpy(sphere_depth(pose, centre, radius)), torch.tensor(K), torch.tensor(pose))
    # the surface along rays of new views (where the raycast finds the zero crossing) ...
    for az in (20.0, 200.0):
        pose = look_at(np.array([np.cos(np.radians(az)), np.sin(np.radians(az)), 0.3]) * 1.3, centre)
        m = raycast(vol, torch.tensor(K), torch.tensor(pose), H, W, fill=True)
        err = np.abs(np.linalg.norm(m.vertices[m.valid].double().numpy() - centre, axis=1) - radius)
        assert len(err) > 0.9 * (sphere_depth(pose, centre, radius) > 0).sum()
        assert np.percentile(err, 99) < vs / 2 and err.max() < vs and np.median(err) < vs / 10, err.max()
    # ... and along the grid's axes: projective distances averaged over views bend it only at grazing
    # incidence, the sphere's rim in every view
    err = np.abs(np.linalg.norm(crossings(vol) - centre, axis=1) - radius)
    assert len(err) > 2000 and np.percentile(err, 95) < vs / 2 and np.median(err) < vs / 5
    # a plane z = 0.05 seen obliquely: every crossing lies within half a voxel of it
    plane = TSDFVolume(VolumeConfig(voxel_size=vs, dims=(64, 64, 64)), -0.315 * np.ones(3))
    pose = look_at(np.array([0.3, -0.2, 1.0]), np.array([0.0, 0.0, 0.05]))
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ pose[:3, :3].T
    depth = ((0.05 - pose[2, 3]) / rays[..., 2]).astype(np.float32)
    plane.integrate(torch.from_numpy(depth), torch.tensor(K), torch.tensor(pose))
    z = crossings(plane)[:, 2]
    assert len(z) > 1000 and np.abs(z - 0.05).max() < vs / 2


def test_bilateral_filter_keeps_holes_and_edges_and_the_pyramid_halves_K():
    d = torch.full((H, W), 1.0)
    d[:, W // 2:] = 1.5  # a depth edge
    d[10:14, 10:14] = 0  # a hole
    noisy = d + 0.002 * torch.randn(H, W, generator=torch.Generator().manual_seed(0)) * (d > 0)
    f = bilateral_filter(noisy)
    assert (f[10:14, 10:14] == 0).all() and (f[d > 0] > 0).all()
    assert (f[:, W // 2 - 1] - 1.0).abs().max() < 0.01 and (f[:, W // 2] - 1.5).abs().max() < 0.01  # edge kept
    assert (f - d)[d > 0].std() < (noisy - d)[d > 0].std() / 2  # noise reduced
    levels = pyramid(f, torch.tensor(K, dtype=torch.float32))
    assert [lv[0].shape for lv in levels] == [(72, 96), (36, 48), (18, 24)]
    assert torch.allclose(levels[1][1][:2], torch.tensor(K, dtype=torch.float32)[:2] / 2)
    n = normal_map(vertex_map(torch.full((H, W), 2.0), torch.tensor(K, dtype=torch.float32)))
    assert torch.allclose(n[:-1, :-1], torch.tensor([0.0, 0.0, -1.0]).expand(H - 1, W - 1, 3), atol=1e-5)


def _render(tmp_path_factory, name, *args):
    out = tmp_path_factory.mktemp("kinfu") / name
    proc = run_cli("render", *args, "--no-progress", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    return _render(tmp_path_factory, "ds", "--scenes", "2", "--frames", "30", "--width", "160", "--height", "120")


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    return open_dataset(_render(tmp_path_factory, "pair", "--scenes", "1", "--frames", "2", "--width", "320", "--height", "240"))


def _fused(ds, scene, frames, poses="gt", stride=1):
    kf = KinectFusion(KinFuConfig(poses=poses, raycast_stride=stride), ds.K, ds.height, ds.width)
    for i in frames:
        f = scene.frame(i)
        kf.process(torch.from_numpy(f.depth), torch.from_numpy(f.pose))
    return kf


def test_raycasting_the_fused_volume_reproduces_the_input_depth(pair):
    scene = pair.scene(pair.scene_names()[0])
    kf = _fused(pair, scene, [0, 1])
    f = scene.frame(1)
    maps = raycast(kf.volume, kf.K, torch.from_numpy(f.pose).float(), pair.height, pair.width, fill=True)
    d = torch.from_numpy(f.depth)
    both = (d > 0) & (maps.depth > 0)
    assert both.sum() > 0.95 * (d > 0).sum()
    err = (maps.depth - d)[both].abs()
    assert err.median() < kf.cfg.volume.voxel_size, err.median()
    # model normals face the camera
    rays = maps.vertices[both] - torch.from_numpy(f.pose[:3, 3]).float()
    assert ((maps.normals[both] * rays).sum(-1) < 0).float().mean() > 0.98


def test_the_model_is_raycast_only_when_read_and_then_from_the_last_fused_pose(pair):
    scene = pair.scene(pair.scene_names()[0])
    kf = _fused(pair, scene, [0, 1])  # dataset poses: nothing reads the model between frames
    assert kf.cast_seconds == 0.0
    f = scene.frame(1)
    want = kf.model_maps(torch.from_numpy(f.pose).float(), torch.from_numpy(f.depth), kf.cfg.raycast_stride)
    maps = kf.maps
    assert kf.cast_seconds > 0.0 and kf.maps is maps  # cast once, on the first read
    assert torch.equal(maps.depth, want.depth) and torch.equal(maps.normals, want.normals)
    # tracking reads it every frame: the cast's seconds are reported as the raycast stage, not tracking's
    icp = _fused(pair, scene, [0], poses="icp")
    icp.track(torch.from_numpy(f.depth))
    res = icp.fuse()
    assert res.seconds["raycast"] > 0.0 and res.seconds["raycast"] == icp.cast_seconds


def test_icp_recovers_a_known_motion_and_flags_a_frame_without_depth(pair):
    scene = pair.scene(pair.scene_names()[0])
    kf = _fused(pair, scene, [0], poses="icp")
    f1 = scene.frame(1)
    p0, p1 = torch.from_numpy(scene.poses[0]).float(), torch.from_numpy(f1.pose).float()
    levels = pyramid(bilateral_filter(torch.from_numpy(f1.depth)), kf.K)
    res = track(levels, kf.maps, p0, p0)  # from the previous pose: the whole motion to find
    assert not res.lost, res.reason
    moved = float(torch.linalg.norm(p1[:3, 3] - p0[:3, 3]))
    assert moved > 0.03  # the orbit's 2.5 degree step
    dT = torch.linalg.inv(p1.double()) @ res.pose.double()
    angle = float(torch.rad2deg(torch.arccos(((torch.trace(dT[:3, :3]) - 1) / 2).clamp(-1, 1))))
    assert float(dT[:3, 3].norm()) < 1e-3 and angle < 0.1, (float(dT[:3, 3].norm()), angle)
    empty = pyramid(torch.zeros_like(torch.from_numpy(f1.depth)), kf.K)
    lost = track(empty, kf.maps, p0, p0)
    assert lost.lost and torch.equal(lost.pose, p0) and "correspondences" in lost.reason
    kf.process(torch.zeros_like(torch.from_numpy(f1.depth)), p1)  # KinectFusion keeps the last pose
    assert kf.lost == [1] and torch.equal(kf.poses[-1], kf.poses[0])


def test_fusing_ground_truth_labels_gives_3d_points_above_95_percent(tmp_path, video):
    stats = fuse_scene(video, "scene_0001", tmp_path / "gt", KinFuConfig(poses="gt"), "gt", progress=False)
    per_class = stats["points_3d"]["per_class"]
    assert len(per_class) >= 4
    for name, pr in per_class.items():
        assert pr["precision"] > 0.95 and pr["recall"] > 0.95, (name, pr)
    assert stats["map_labels_2d"]["pixel_accuracy"] > 0.95
    # tracked poses on the same video: on the dataset's trajectory within millimetres, nothing lost
    icp = fuse_scene(video, "scene_0001", tmp_path / "icp", KinFuConfig(poses="icp"), "none", progress=False)
    assert icp["lost_frames"] == [] and icp["ate"]["rmse"] < 0.005, icp["ate"]
    _, poses = read_tum(tmp_path / "icp" / "trajectory.txt")
    assert poses.shape == (30, 4, 4)
    assert (tmp_path / "gt" / "map.ply").stat().st_size > 1000


def test_a_map_of_every_nth_frame_is_tracked_over_every_frame(tmp_path, video):
    # the dataset's poses: the same map, labels and scores as the video read every 10th frame
    a = fuse_scene(video, "scene_0001", tmp_path / "a", KinFuConfig(poses="gt"), "gt", progress=False, frame_step=10)
    b = fuse_scene(DataSpec(str(video), frame_step=10), "scene_0001", tmp_path / "b", KinFuConfig(poses="gt"), "gt",
                   progress=False)
    assert a["frames"] == b["frames"] == 3 and a["tracked_frames"] == 3
    assert (tmp_path / "a" / "map.ply").read_bytes() == (tmp_path / "b" / "map.ply").read_bytes()
    assert a["points_3d"] == b["points_3d"] and a["map_labels_2d"] == b["map_labels_2d"]
    # KinectFusion's poses: 25 degrees of orbit between mapped frames lose the track when only they are
    # tracked; tracking the frames between (0-20) keeps it
    icp = fuse_scene(video, "scene_0001", tmp_path / "icp", KinFuConfig(poses="icp"), "none", progress=False, frame_step=10)
    alone = fuse_scene(DataSpec(str(video), frame_step=10), "scene_0001", tmp_path / "alone", KinFuConfig(poses="icp"),
                       "none", progress=False)
    assert icp["frames"] == 3 and icp["tracked_frames"] == 21 and icp["lost_frames"] == []
    assert icp["ate"]["rmse"] < 0.002 and alone["ate"]["rmse"] > 0.05, (icp["ate"], alone["ate"])
    assert read_tum(tmp_path / "icp" / "trajectory.txt")[1].shape == (3, 4, 4)  # the mapped frames' poses


@pytest.mark.parametrize("stride", [1, 2])
def test_map_association_agrees_with_the_instances(video, stride):
    ds = open_dataset(video)
    scene = ds.scene("scene_0001")
    kf = _fused(ds, scene, range(5), poses="icp", stride=stride)  # tracking's maps at 1/stride; association's full
    f = scene.frame(5)
    res = kf.track(torch.from_numpy(f.depth), torch.from_numpy(f.pose))
    a = kf.map_association(torch.from_numpy(f.depth), res.pose)
    prev = scene.frame(4)
    q = association_quality(a, torch.from_numpy(f.depth)[None], torch.from_numpy(f.instance.astype(np.int64))[None],
                            torch.from_numpy(prev.instance.astype(np.int64))[None])
    assert q["associated_fraction"] > 0.9 and q["instance_agreement"] > 0.9, q
    # labels every 2nd frame: frame 7 associated with frame 5 (the states' pixels), frame 6 fused between
    kf.fuse()
    f6, f7 = scene.frame(6), scene.frame(7)
    kf.process(torch.from_numpy(f6.depth), torch.from_numpy(f6.pose))
    res = kf.track(torch.from_numpy(f7.depth), torch.from_numpy(f7.pose))
    inst = lambda fr: torch.from_numpy(fr.instance.astype(np.int64))[None]  # noqa: E731
    back = kf.map_association(torch.from_numpy(f7.depth), res.pose, prev_pose=kf.poses[5])
    q5 = association_quality(back, torch.from_numpy(f7.depth)[None], inst(f7), inst(f))
    last = kf.map_association(torch.from_numpy(f7.depth), res.pose)  # the last frame's (6) pixels, not 5's
    q6 = association_quality(last, torch.from_numpy(f7.depth)[None], inst(f7), inst(f))
    assert q5["associated_fraction"] > 0.9 and q5["instance_agreement"] > 0.9, q5
    assert not torch.equal(back.u0, last.u0) and q5["instance_agreement"] > q6["instance_agreement"], (q5, q6)


def test_ate_is_horn_aligned_and_rpe_measures_steps(tmp_path):
    n, d = 40, 0.003
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, :3, 3] = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], 1)
    est = gt.copy()
    est[:, 2, 3] += d * (-1.0) ** np.arange(n)  # zero-mean, uncorrelated with the positions: RMSE d
    offset = look_at(np.array([0.3, -2.0, 0.7]), np.zeros(3))  # a known rigid offset of the whole estimate
    moved = offset @ est
    assert abs(ate(moved, gt)["rmse"] - d) < 1e-9
    assert ate(offset @ gt, gt)["rmse"] < 1e-9
    R, t = horn_alignment(moved[:, :3, 3], gt[:, :3, 3])
    assert np.allclose(R @ offset[:3, :3], np.eye(3), atol=1e-6)
    step = rpe(moved, gt)
    assert abs(step["trans_rmse"] - 2 * d) < 1e-9 and step["rot_rmse_deg"] < 1e-6
    write_tum(tmp_path / "t.txt", moved)
    stamps, back = read_tum(tmp_path / "t.txt")
    assert np.allclose(back, moved, atol=1e-8) and np.array_equal(stamps, np.arange(n))


def test_fuse_cli_writes_its_files_and_rejects_bad_input(tmp_path, video):
    bench = functools.partial(run_bench, timeout=600)  # the test's own bound, as before
    out = tmp_path / "fuse"
    proc = bench("fuse", "--data", str(video), "--scene", "scene_0001", "--poses", "icp", "--labels", "gt",
                 "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    stats = json.loads((out / "stats.json").read_text())
    assert {"trajectory.txt", "map.ply", "stats.json", "fuse_config.json"} <= {p.name for p in out.iterdir()}
    assert set(stats["stage_fps"]) >= {"track", "integrate", "raycast"} and stats["peak_rss_bytes"] > 0
    for args, want in ((["--scene", "scene_9999"], "has no scene 'scene_9999' (it has scene_0000, scene_0001)"),
                       (["--scene", "scene_0001", "--poses", "slam"], "unknown --poses 'slam'; expected one of icp, gt"),
                       (["--scene", "scene_0001", "--labels", str(tmp_path / "missing.pt")],
                        "--labels must be gt, none or a checkpoint file"),
                       (["--scene", "scene_0001", "--association", "graph"], "--association")):
        bad = bench("fuse", "--data", str(video), "--out", str(tmp_path / "bad"), "--no-progress", *args)
        assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
        assert bad.stderr.startswith("darnn-bench: error: ") and want in bad.stderr, bad.stderr
        assert not (tmp_path / "bad").exists()
    with pytest.raises(UserError, match="nothing does not exist"):
        fuse_scene(tmp_path / "nothing", "scene_0001", tmp_path / "x", progress=False)


def test_fuse_through_the_map_with_a_darnn_from_the_command_line(tmp_path_factory, tmp_path):
    """--labels CHECKPOINT --association map: DA-RNN's states carried through the map's raycast (a tiny
    video and map: the path, not the speed)."""
    from darnn.train import TrainConfig, train

    data = _render(tmp_path_factory, "tiny", "--scenes", "2", "--frames", "5", "--width", "64", "--height", "48")
    cfg = TrainConfig(model="darnn", input="rgbd", width=0.125, dim=16, iterations=2, lr=0.01, checkpoint_every=2,
                      device="cpu", jitter=False)
    train(cfg, data, tmp_path / "net", progress=False)
    out = tmp_path / "map"
    proc = run_bench("fuse", "--data", str(data), "--scene", "scene_0001", "--poses", "gt", "--labels",
                     str(tmp_path / "net" / "checkpoint.pt"), "--association", "map", "--voxel-size", "0.01",
                     "--dims", "128,128,128", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    stats = json.loads((out / "stats.json").read_text())
    assert stats["association"] == "map" and stats["frames"] == 5 and (out / "map.ply").stat().st_size > 1000
    assert stats["stage_seconds"]["association"] > 0  # frames 2-5 were associated through the map
    assert 0 <= stats["map_labels_2d"]["pixel_accuracy"] <= 1
    # every 2nd frame labelled: the states go from frame 0 to 2 to 4 through the map seen from 0 and 2
    from darnn.kinfu import KinFuConfig, VolumeConfig

    kc = KinFuConfig(volume=VolumeConfig(voxel_size=0.01, dims=(128, 128, 128), kind="dense"), poses="gt")
    every = fuse_scene(data, "scene_0001", tmp_path / "every2", kc, str(tmp_path / "net" / "checkpoint.pt"), "map",
                       "cpu", False, label_every=2)
    assert every["label_every"] == 2 and every["stage_seconds"]["association"] > 0


def test_tsdf_running_average_of_two_depths_and_the_weight_cap():
    """A frontal plane at 1.00 m, then at 1.04 m, seen from the origin along +z (truncation 4 cm): along the
    optical axis the stored TSDF is the mean of the two truncated distances min((d - z) / 0.04, 1): between
    the planes (2.04 - 2z) / 0.08, in front of both ((1.00 - z) / 0.04 + 1) / 2 within the band, and the
    second's alone, (1.04 - z) / 0.04, behind the first plane's band (z > 1.04)."""
    vs = 0.01
    vol = TSDFVolume(VolumeConfig(voxel_size=vs, dims=(16, 16, 32), max_weight=3.0), [-0.08, -0.08, 0.85])
    Kt, pose = torch.tensor(K, dtype=torch.float32), torch.eye(4)
    for d in (1.00, 1.04):
        vol.integrate(torch.full((H, W), d), Kt, pose)
    z = 0.85 + vs * np.arange(32)
    t, w = vol.tsdf.numpy()[:, 8, 8].copy(), vol.weight.numpy()[:, 8, 8].copy()  # the column at x = y = 0
    both, second = (z >= 0.96) & (z <= 1.04 + 1e-6), (z > 1.04 + 1e-6) & (z < 1.08 - 1e-6)  # 1.08: on the edge
    between, front = both & (z >= 1.00 - 1e-6), both & (z < 1.00 - 1e-6)
    np.testing.assert_allclose(t[between], (2.04 - 2 * z[between]) / 0.08, atol=1e-4)
    np.testing.assert_allclose(t[front], ((1.00 - z[front]) / 0.04 + 1) / 2, atol=1e-4)
    np.testing.assert_allclose(t[second], (1.04 - z[second]) / 0.04, atol=1e-4)
    assert (w[both] == 2).all() and (w[second] == 1).all() and (w[z > 1.08 + 1e-6] == 0).all()
    assert (t[z < 0.96 - 1e-6] == 1).all()  # free space in front: the truncated distance, +1
    for _ in range(4):  # three more at 1.00 m: the weight stops at the cap, the average keeps moving
        vol.integrate(torch.full((H, W), 1.00), Kt, pose)
    w = vol.weight.numpy()[:, 8, 8]
    assert (w[both] == 3).all()
    # at z = 1.02 (0 after the two planes) the 1.00 m plane says -0.5 four times: (0 * 2 - 0.5) / 3 = -1/6 at
    # weight 3, then at the cap each counts a quarter: -1/4, -5/16, -23/64
    k = int(np.argmin(np.abs(z - 1.02)))
    assert t[k] == pytest.approx(0.0, abs=1e-5)
    assert vol.tsdf.numpy()[k, 8, 8] == pytest.approx(-23 / 64, abs=1e-5)


def test_se3_exp_is_rodrigues_then_the_translation():
    from scipy.spatial.transform import Rotation

    from darnn.kinfu.icp import se3_exp

    rng = np.random.default_rng(3)
    for xi in [np.zeros(6), np.array([1e-9, 0, 0, 0.1, 0.2, 0.3]), *rng.normal(0, 0.5, (5, 6)),
               np.array([np.pi - 1e-6, 0, 0, 0, 0, 0])]:
        T = se3_exp(xi)
        np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(xi[:3]).as_matrix(), atol=1e-9)
        np.testing.assert_allclose(T[:3, 3], xi[3:], atol=1e-12)  # not the SE(3) exponential's V t: documented
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


def test_icp_on_a_lone_plane_is_ill_conditioned_and_too_far_is_lost():
    """A plane constrains 3 of the 6 degrees of freedom: ICP says so instead of sliding along it. A frame
    displaced beyond the correspondence distance finds no correspondences."""
    cfg = KinFuConfig(poses="icp", volume=VolumeConfig(voxel_size=0.02, dims=(64, 64, 64), kind="dense"),
                      box_centre=(0, 0, 1.0))
    kf = KinectFusion(cfg, K, H, W)
    pose = torch.eye(4)
    kf.process(torch.full((H, W), 1.0), pose)
    levels = pyramid(bilateral_filter(torch.full((H, W), 1.0)), kf.K)
    res = track(levels, kf.maps, pose, pose)
    assert res.lost and "ill-conditioned" in res.reason, res.reason
    far = pose.clone()
    far[2, 3] = -0.5  # half a metre back: every point beyond the correspondence distance
    res = track(levels, kf.maps, pose, far)
    assert res.lost and ("correspondences" in res.reason or "ill-conditioned" in res.reason), res.reason
