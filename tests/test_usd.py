"""scene.usda: opened with pxr.Usd, labels checked, and its camera projecting like the dataset's K and pose."""
import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSemantics

from conftest import run_cli
from scenegen.layouts import open_dataset
from scenegen.geometry import intrinsics_matrix, invert_pose, project, transform_points
from scenegen.usd import camera_apertures


def usd_project(stage, t, point, width, height):
    """Pixel (u, v), centres at integers, of a world point through the stage's camera at time code t."""
    frustum = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).GetCamera(Usd.TimeCode(t)).frustum
    ndc = (frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix()).Transform(Gf.Vec3d(*point))
    return np.array([(ndc[0] + 1) / 2 * width - 0.5, (1 - ndc[1]) / 2 * height - 0.5])


def test_scene_usda_labels_and_camera(tmp_path):
    out = tmp_path / "ds"
    proc = run_cli("render", "--scenes", "1", "--frames", "12", "--width", "64", "--height", "48", "--no-progress",
                   "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    ds = open_dataset(out)
    scene = ds.scene("scene_0000")
    stage = Usd.Stage.Open(str(scene.usd_path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert stage.GetEndTimeCode() == 11
    for obj in scene.objects:
        prim = stage.GetPrimAtPath(f"/World/Objects/obj_{obj.instance_id:02d}_{obj.class_name}")
        labels = UsdSemantics.LabelsAPI.Get(prim, "class").GetLabelsAttr().Get()
        assert list(labels) == [obj.class_name]
        assert prim.GetAttribute("scenegen:classId").Get() == obj.class_id
        assert prim.GetAttribute("scenegen:modelId").Get() == obj.model_id
        assert prim.GetAttribute("scenegen:source").Get() == obj.source
        world = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(0))).T
        np.testing.assert_allclose(world, obj.pose @ np.diag([obj.scale] * 3 + [1.0]), atol=1e-9)
    for k in (0, 7, 11):
        for obj in scene.objects:
            centre = obj.pose[:3, 3] + [0.0, 0.0, 0.05]
            uv, z = project(transform_points(invert_pose(scene.poses[k]), centre[None]), ds.K)
            if z[0] > 0:
                np.testing.assert_allclose(usd_project(stage, k, centre, ds.width, ds.height), uv[0], atol=1e-3)


@pytest.mark.parametrize("K,size", [(intrinsics_matrix(700, 700, 320, 240), (640, 480)),
                                    (intrinsics_matrix(55, 61, 20.3, 30.9), (64, 48))])
def test_apertures_reproduce_off_centre_and_non_square_intrinsics(tmp_path, K, size):
    from pxr import Usd as U

    stage = U.Stage.CreateInMemory()
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    for name, value in camera_apertures(K, *size).items():
        cam.GetPrim().GetAttribute(name).Set(float(value))
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.5, 0.5, 20), rng.uniform(-0.4, 0.4, 20), rng.uniform(1, 3, 20)])
    uv, _ = project(pts, K)
    gl_pts = pts * [1, -1, -1]  # OpenCV camera frame -> the USD camera's (identity transform)
    got = np.array([usd_project(stage, 0, p, *size) for p in gl_pts])
    np.testing.assert_allclose(got, uv, atol=1e-4)  # USD stores camera attributes as float32
