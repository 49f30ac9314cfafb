"""The picture of a semantic map (benchmark.map_figure): the whole map in view, in its class colours,
whatever way the video's first camera faced."""
import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from benchmark.map_figure import FOV_Y, render_map, viewing_pose
from darnn.kinfu.trajectory import write_tum


@pytest.mark.parametrize("euler", [(0, 0, 0), (120, -30, 45)])
def test_the_viewing_pose_looks_at_the_centre_from_where_the_sphere_fits(euler):
    first = np.eye(4)
    first[:3, :3] = Rotation.from_euler("xyz", euler, degrees=True).as_matrix()
    first[:3, 3] = (0.3, -2.0, 1.0)
    centre, radius = np.array([1.0, 2.0, 0.5]), 0.8
    pose = viewing_pose(first, centre, radius)
    assert np.allclose(pose[:3, :3], first[:3, :3])  # the first camera's orientation kept
    in_cam = np.linalg.inv(pose) @ np.append(centre, 1.0)
    assert np.allclose(in_cam[:2], 0.0, atol=1e-9) and in_cam[2] > 0  # on the optical axis, in front
    assert np.degrees(np.arcsin(radius / in_cam[2])) < np.degrees(FOV_Y / 2)  # the sphere inside the view


def test_a_rendered_map_is_all_in_the_picture_in_its_class_colours(tmp_path, gl_platform):
    box = trimesh.creation.box((1.0, 0.6, 0.4))
    box.apply_translation((2.0, -1.0, 0.5))
    box.visual.vertex_colors = np.tile([200, 30, 30, 255], (len(box.vertices), 1)).astype(np.uint8)
    box.export(tmp_path / "map.ply")
    pose = np.eye(4)  # a camera looking down +Y (its z axis) from the origin, upside down: any frame works
    pose[:3, :3] = Rotation.from_euler("x", -90, degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    write_tum(tmp_path / "trajectory.txt", pose[None])
    render_map(tmp_path / "map.ply", tmp_path / "trajectory.txt", tmp_path / "map.png", size=(160, 120))
    img = np.asarray(Image.open(tmp_path / "map.png").convert("RGB")).astype(int)
    assert img.shape == (120, 160, 3)
    red = (img[..., 0] > 80) & (img[..., 0] > 2 * img[..., 1]) & (img[..., 0] > 2 * img[..., 2])
    assert red.mean() > 0.03  # the map is seen, in its colour (lit, so not exactly 200, 30, 30)
    border = np.concatenate([red[0], red[-1], red[:, 0], red[:, -1]])
    assert not border.any()  # all of it inside the picture
    assert (img[~red] > 240).all(axis=-1).mean() > 0.9  # the rest is the white background
    rows, cols = np.nonzero(red)
    assert abs(rows.mean() - 59.5) < 12 and abs(cols.mean() - 79.5) < 12  # centred
