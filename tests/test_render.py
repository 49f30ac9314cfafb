"""Rendering through a real pyrender context: geometry and label correctness."""
import numpy as np
import pytest
import trimesh

from conftest import mesh_in_world
from scenegen.assets import Asset, Part, ProceduralLibrary
from scenegen.compose import PlacedObject, SceneSpec, compose_scene
from scenegen.config import GeneratorConfig, RenderConfig
from scenegen.geometry import depth_to_world, intrinsics_matrix, invert_pose, look_at, project, transform_points


def _box_scene(K_frames):
    """A 1 m cube at the origin seen by cameras (frames, 4, 4)."""
    box = Asset("can", "box", "test", [Part(trimesh.creation.box((1.0, 1.0, 1.0)))])
    obj = PlacedObject(2, box, 1.0, np.eye(4))
    return SceneSpec(0, "train", [obj], [], 1.0, (0, 0, 0), K_frames), obj


def test_pixel_centres_follow_opencv_convention_with_off_centre_principal_point(make_renderer):
    # A cube face at z = 0.5 seen head-on: its silhouette edges must land where K projects them.
    K = intrinsics_matrix(60.0, 60.0, 27.3, 20.6)  # principal point well off the image centre
    pose = look_at([0.2, -0.1, 2.5], [0.2, -0.1, 0.0], up=(0, 1, 0))
    spec, obj = _box_scene(pose[None])
    r = make_renderer(64, 48, K)
    r.set_scene(spec)
    frame = r.render(pose)
    corners = transform_points(invert_pose(pose), np.array([[-0.5, -0.5, 0.5], [0.5, 0.5, 0.5]]))
    uv, _ = project(corners, K)
    (u0, u1), (v0, v1) = sorted(uv[:, 0]), sorted(uv[:, 1])
    v, u = np.mgrid[0:48, 0:64]
    inside = (u > u0) & (u < u1) & (v > v0) & (v < v1)
    assert np.array_equal(frame.label > 0, inside)
    np.testing.assert_allclose(frame.depth[inside], 2.0, atol=1e-4)  # planar depth, not ray length


@pytest.fixture(scope="module")
def full_res_scene():
    cfg = GeneratorConfig(frames=40, render=RenderConfig())
    return cfg, compose_scene(cfg, 4, ProceduralLibrary())


def test_depth_back_projects_onto_the_meshes_at_640x480(make_renderer, full_res_scene):
    cfg, spec = full_res_scene
    K = intrinsics_matrix(*cfg.render.intrinsics())
    r = make_renderer(640, 480, K)
    r.set_scene(spec)
    rng = np.random.default_rng(0)
    for t in (0, 25):
        frame = r.render(spec.camera_poses[t])
        for obj in spec.objects:
            mask = frame.instance == obj.instance_id
            if mask.sum() < 20:
                continue
            pts = depth_to_world(np.where(mask, frame.depth, 0), K, spec.camera_poses[t])
            pts = pts[rng.choice(len(pts), size=min(len(pts), 1500), replace=False)]
            _, dist, _ = trimesh.proximity.closest_point(mesh_in_world(obj), pts)
            assert np.median(dist) < 1e-3, (t, obj.class_name, np.median(dist))


def test_two_frames_agree_in_world_space(make_renderer, full_res_scene):
    cfg, spec = full_res_scene
    K = intrinsics_matrix(*cfg.render.intrinsics())
    r = make_renderer(640, 480, K)
    r.set_scene(spec)
    a, b = r.render(spec.camera_poses[10]), r.render(spec.camera_poses[14])  # 10 degrees apart
    world = depth_to_world(a.depth, K, spec.camera_poses[10])
    inst_a = a.instance[a.depth > 0]
    uv, z = project(transform_points(invert_pose(spec.camera_poses[14]), world), K)
    px = np.rint(uv).astype(int)
    ok = (px[:, 0] >= 0) & (px[:, 0] < 640) & (px[:, 1] >= 0) & (px[:, 1] < 480)
    zb = b.depth[px[ok, 1], px[ok, 0]]
    visible = np.abs(zb - z[ok]) < 0.01  # not occluded in frame b
    assert visible.mean() > 0.8
    assert np.median(np.abs(zb - z[ok])[visible]) < 1e-3
    assert (b.instance[px[ok, 1], px[ok, 0]][visible] == inst_a[ok][visible]).mean() > 0.99


def test_labels_agree_with_depth_and_instances(make_renderer, full_res_scene):
    cfg, spec = full_res_scene
    K = intrinsics_matrix(*cfg.render.intrinsics())
    r = make_renderer(640, 480, K)
    r.set_scene(spec)
    frame = r.render(spec.camera_poses[5])
    assert np.array_equal(frame.label > 0, frame.depth > 0)
    assert np.array_equal(frame.instance > 0, frame.depth > 0)
    for obj in spec.objects:
        assert set(np.unique(frame.label[frame.instance == obj.instance_id])) <= {obj.class_id}
    assert frame.color.dtype == np.uint8 and frame.color.shape == (480, 640, 3)


def test_seg_pass_has_no_holes_where_faces_are_wound_inwards(make_renderer):
    # A cube with every face reversed: culled in a one-sided pass, yet it must still be labelled.
    K = intrinsics_matrix(60.0, 60.0, 32.0, 24.0)
    pose = look_at([1.5, -2.0, 1.8], [0.0, 0.0, 0.0])
    inside_out = trimesh.creation.box((1.0, 1.0, 1.0))
    inside_out.faces = inside_out.faces[:, ::-1]
    asset = Asset("can", "inverted", "test", [Part(inside_out, double_sided=True)])
    spec = SceneSpec(0, "train", [PlacedObject(2, asset, 1.0, np.eye(4))], [], 1.0, (0, 0, 0), pose[None])
    r = make_renderer(64, 48, K)
    r.set_scene(spec)
    frame = r.render(pose)
    normal = Asset("can", "normal", "test", [Part(trimesh.creation.box((1.0, 1.0, 1.0)))])
    r.set_scene(SceneSpec(0, "train", [PlacedObject(2, normal, 1.0, np.eye(4))], [], 1.0, (0, 0, 0), pose[None]))
    ref = r.render(pose)
    assert np.array_equal(frame.label > 0, ref.label > 0) and (ref.label > 0).sum() > 300
    # Seen from outside, the inverted cube shows its far faces: deeper, but the same silhouette.
    assert (frame.depth[ref.depth > 0] >= ref.depth[ref.depth > 0] - 1e-4).all()


def test_all_six_point_lights_light_the_scene(make_renderer):
    # pyrender binds only 4 lights of a kind unless raised; each of the protocol's 6 must count.
    K = intrinsics_matrix(60.0, 60.0, 32.0, 24.0)
    pose = look_at([0.0, -2.0, 1.5], [0.0, 0.0, 0.0])
    asset = Asset("can", "box", "test", [Part(trimesh.creation.box((1.0, 1.0, 1.0)), color=(0.5, 0.5, 0.5, 1.0))])
    from scenegen.compose import PointLightSpec

    lights = [PointLightSpec(np.array([np.cos(a) * 5, np.sin(a) * 5, 4.0]), 1.0, 20.0) for a in np.linspace(0, 5, 6)]
    r = make_renderer(64, 48, K)
    means = []
    for n in range(1, 7):
        r.set_scene(SceneSpec(0, "train", [PlacedObject(2, asset, 1.0, np.eye(4))], lights[:n], 0.0, (0, 0, 0),
                              pose[None]))
        means.append(r.render(pose).color.astype(float).mean())
    assert all(b > a + 0.05 for a, b in zip(means, means[1:])), means


def test_corner_normals_are_smooth_on_curves_and_sharp_on_edges():
    from scenegen.render import corner_normals

    cyl = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=32)
    n = corner_normals(cyl)
    corners = cyl.vertices[cyl.faces]
    side = np.abs(cyl.face_normals[:, 2]) < 0.5
    radial = corners[side] * [1, 1, 0]
    radial /= np.linalg.norm(radial, axis=-1, keepdims=True)
    np.testing.assert_allclose(n[side], radial, atol=1e-9)  # smooth around the side
    np.testing.assert_allclose(n[~side], cyl.face_normals[~side][:, None].repeat(3, 1), atol=1e-9)  # flat caps
    box = trimesh.creation.box((1, 2, 3))
    np.testing.assert_allclose(corner_normals(box), box.face_normals[:, None].repeat(3, 1), atol=1e-12)
