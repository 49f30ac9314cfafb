import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import mesh_in_world
from scenegen.assets import ProceduralLibrary
from scenegen.classes import TABLETOP_CLASSES
from scenegen.compose import PlacementError, compose_scene
from scenegen.config import GeneratorConfig, PlacementConfig

LIB = ProceduralLibrary()


@pytest.mark.parametrize("index", [0, 1, 7, 60])
def test_scene_has_table_and_five_distinct_classes_resting_apart(index):
    cfg = GeneratorConfig(scenes=100, frames=5)
    spec = compose_scene(cfg, index, LIB)
    table, objects = spec.objects[0], spec.objects[1:]
    assert table.class_name == "table" and table.instance_id == 1
    assert len(objects) == 5 and len({o.class_name for o in objects}) == 5
    assert all(o.class_name in TABLETOP_CLASSES for o in objects)
    assert [o.instance_id for o in objects] == [2, 3, 4, 5, 6]

    table_mesh = mesh_in_world(table)
    top_z = table_mesh.bounds[1, 2]
    assert table_mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-9)  # on the ground plane
    assert np.ptp(table_mesh.bounds[:, :2], axis=0).max() == pytest.approx(1.0)
    margin = cfg.placement.margin
    meshes = [mesh_in_world(o) for o in objects]
    for o, m in zip(objects, meshes):
        assert m.bounds[0, 2] == pytest.approx(top_z, abs=1e-9)  # lowest point on the top surface
        own_size = np.ptp(o.asset.bounds, axis=0).max() * o.scale  # longest side in the object's own frame
        assert own_size == pytest.approx({"monitor": 0.4, "keyboard": 0.4, "cap": 0.3}.get(o.class_name, 0.2))
        assert (m.vertices[:, :2] >= table_mesh.bounds[0, :2] + margin - 1e-9).all()
        assert (m.vertices[:, :2] <= table_mesh.bounds[1, :2] - margin + 1e-9).all()
    for i in range(len(meshes)):
        for j in range(i + 1, len(meshes)):
            d, _ = cKDTree(meshes[i].vertices[:, :2]).query(meshes[j].vertices[:, :2])
            assert d.min() >= margin - 1e-9, (objects[i].class_name, objects[j].class_name)


def test_train_and_test_scenes_use_disjoint_models():
    cfg = GeneratorConfig(scenes=20, frames=1)
    ids = {s: set() for s in ("train", "test")}
    for i in range(20):
        spec = compose_scene(cfg, i, LIB)
        ids[spec.split] |= {o.asset.model_id for o in spec.objects}
    assert ids["train"] and ids["test"] and ids["train"].isdisjoint(ids["test"])


def test_camera_orbit_follows_protocol():
    cfg = GeneratorConfig(frames=100)
    spec = compose_scene(cfg, 3, LIB)
    eyes = spec.camera_poses[:, :3, 3]
    dist = np.linalg.norm(eyes - spec.target, axis=1)
    np.testing.assert_allclose(dist, 1.2, atol=1e-9)
    to_target = (spec.target - eyes) / dist[:, None]
    np.testing.assert_allclose(np.einsum("ij,ij->i", spec.camera_poses[:, :3, 2], to_target), 1.0, atol=1e-12)
    elev = np.degrees(np.arcsin((eyes[:, 2] - spec.target[2]) / dist))
    assert 30.0 <= elev[0] <= 40.0 and np.abs(np.diff(elev)).max() < 0.6
    az = np.unwrap(np.arctan2(eyes[:, 1], eyes[:, 0]))
    steps = np.degrees(np.diff(az))
    assert steps.mean() == pytest.approx(2.5, abs=0.05) and steps.std() < 0.3
    assert 240 < np.degrees(az[-1] - az[0]) < 255  # the protocol's ~250 degree sweep


def test_lights_follow_protocol():
    cfg = GeneratorConfig(frames=1)
    for i in range(10):
        spec = compose_scene(cfg, i, LIB)
        assert 4 <= len(spec.lights) <= 6 and 0.0 <= spec.ambient <= 1.0
        for light in spec.lights:
            offset = light.position - spec.target
            d = np.linalg.norm(offset)
            assert 8.0 <= d <= 12.0 and 0.0 <= offset[2] / d <= 1.0
            assert light.intensity == pytest.approx(light.energy * d**2 * cfg.lights.intensity_scale)


def test_same_seed_same_scene_other_seed_other_scene():
    a = compose_scene(GeneratorConfig(seed=5, frames=10), 2, LIB)
    b = compose_scene(GeneratorConfig(seed=5, frames=10), 2, LIB)
    c = compose_scene(GeneratorConfig(seed=6, frames=10), 2, LIB)
    assert np.array_equal(a.camera_poses, b.camera_poses) and np.array_equal(a.objects[3].pose, b.objects[3].pose)
    assert not np.array_equal(a.camera_poses, c.camera_poses)


def test_impossible_placement_is_a_clear_error():
    cfg = GeneratorConfig(frames=1, placement=PlacementConfig(margin=0.3, max_tries=50, layout_attempts=2))
    with pytest.raises(PlacementError, match="could not fit .* margin 0.3 m"):
        compose_scene(cfg, 0, LIB)
