import numpy as np
import pytest

from scenegen.config import RenderConfig
from scenegen.geometry import (backproject, intrinsics_matrix, invert_pose, look_at, project, spherical_to_cartesian,
                               transform_points)


def test_look_at_points_optical_axis_at_target_and_keeps_x_level():
    eye, target = np.array([1.0, -2.0, 1.5]), np.array([0.1, 0.2, 0.7])
    pose = look_at(eye, target)
    R = pose[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    z = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(R[:, 2], z, atol=1e-12)
    assert abs(R[2, 0]) < 1e-12  # x axis is horizontal
    assert R[2, 1] < 0  # image y (down) points down in the world: the camera is upright


def test_look_at_roll_turns_about_optical_axis():
    eye, target = np.array([0.0, -1.0, 0.5]), np.zeros(3)
    a, b = look_at(eye, target), look_at(eye, target, roll=np.radians(10))
    np.testing.assert_allclose(a[:3, 2], b[:3, 2], atol=1e-12)
    assert np.degrees(np.arccos(np.clip(a[:3, 0] @ b[:3, 0], -1, 1))) == pytest.approx(10.0)


def test_backproject_project_round_trip():
    K = intrinsics_matrix(70.0, 72.0, 31.0, 25.5)
    depth = np.random.default_rng(0).uniform(0.5, 3.0, size=(48, 64)).astype(np.float32)
    pts = backproject(depth, K)
    uv, z = project(pts, K)
    v, u = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(uv[..., 0], u, atol=1e-9)
    np.testing.assert_allclose(uv[..., 1], v, atol=1e-9)
    np.testing.assert_allclose(z, depth, rtol=1e-6)


def test_invert_pose_and_transform():
    pose = look_at([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], roll=0.3)
    pts = np.random.default_rng(1).normal(size=(10, 3))
    np.testing.assert_allclose(transform_points(invert_pose(pose), transform_points(pose, pts)), pts, atol=1e-12)


def test_spherical_to_cartesian_distance_and_elevation():
    p = spherical_to_cartesian(1.2, np.radians(40), np.radians(35))
    assert np.linalg.norm(p) == pytest.approx(1.2)
    assert np.degrees(np.arcsin(p[2] / 1.2)) == pytest.approx(35)


def test_intrinsics_scale_with_image_size():
    assert RenderConfig().intrinsics() == (700.0, 700.0, 320.0, 240.0)
    assert RenderConfig(width=64, height=48).intrinsics() == pytest.approx((70.0, 70.0, 32.0, 24.0))
