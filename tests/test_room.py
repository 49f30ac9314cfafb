"""The room protocol (`scenegen render --protocol rgbd-scenes`): rooms with furniture along handheld walks."""
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import mesh_in_world, run_cli
from scenegen.assets import ProceduralLibrary
from scenegen.assets.furniture import WALL
from scenegen.classes import class_spec
from scenegen.compose import compose_scene
from scenegen.config import GeneratorConfig
from scenegen.room import room_interior

LIB = ProceduralLibrary()
CFG = GeneratorConfig.for_protocol("rgbd-scenes", frames=300)


@pytest.fixture(scope="module")
def rooms():
    return [compose_scene(CFG, i, LIB) for i in range(CFG.scenes)]


def test_the_classes_are_rgbd_scenes_v2s_in_the_authors_numbering(rooms):
    from scenegen.classes import classes
    from scenegen.layouts.rgbd_scenes_v2 import CLASS_NAMES

    # the manifest and the v2 layout's spec are written apart; they must agree id for id
    assert [c.name for c in classes("rgbd-scenes")] == list(CLASS_NAMES)
    assert [c.id for c in classes("rgbd-scenes")] == list(range(10))
    seen = {(o.class_name, o.class_id) for s in rooms for o in s.objects}
    assert {name for name, _ in seen} == set(CLASS_NAMES)  # every class stands in some room
    assert all(cid == CLASS_NAMES.index(name) for name, cid in seen)
    for s in rooms:  # the room is background and instance 0; every other object has its own id
        assert (s.objects[0].class_name, s.objects[0].instance_id) == ("background", 0)
        ids = [o.instance_id for o in s.objects[1:]]
        assert ids == list(range(1, len(s.objects)))
        assert [o.class_name for o in s.objects[1:4]] == ["sofa", "coffee_table", "table"]


def test_furniture_stands_on_the_floor_inside_the_room_apart(rooms):
    for s in rooms:
        room = mesh_in_world(s.objects[0])
        floor = s.objects[0].asset.parts[0].mesh.bounds[1, 2] + s.objects[0].pose[2, 3]
        assert floor == pytest.approx(0.0, abs=1e-9)
        inner = (room.bounds[1, :2] - room.bounds[0, :2]) / 2 - WALL
        furniture = [o for o in s.objects if o.class_name in ("sofa", "coffee_table", "table", "office_chair")]
        meshes = [mesh_in_world(o) for o in furniture]
        for o in furniture:  # each piece at its class's size, whichever model it is (two chairs alike)
            assert np.ptp(o.asset.bounds, axis=0).max() * o.scale == pytest.approx(class_spec(o.class_name, "rgbd-scenes").size)
        for m in meshes:
            assert m.bounds[0, 2] == pytest.approx(0.0, abs=1e-9)
            assert (np.abs(m.vertices[:, :2]) < inner).all()
        for i in range(len(meshes)):  # no two pieces pass through each other
            for j in range(i + 1, len(meshes)):
                assert not (meshes[i].contains(meshes[j].vertices[::7]).any() if meshes[i].is_watertight else False)
        # sofa and coffee table: the table before the sofa's front, 35 cm clear of it
        sofa, coffee = meshes[0], meshes[1]
        gap, _ = cKDTree(sofa.vertices[:, :2]).query(coffee.vertices[:, :2])
        assert gap.min() > 0.2


def test_table_top_objects_rest_on_the_two_tables(rooms):
    for s in rooms:
        tables = {o.instance_id: mesh_in_world(o) for o in s.objects[2:4]}
        for o in s.objects[4:]:
            if o.class_name == "office_chair":
                continue
            m = mesh_in_world(o)
            under = [t for t in tables.values() if (m.vertices[:, :2].min(0) >= t.bounds[0, :2]).all()
                     and (m.vertices[:, :2].max(0) <= t.bounds[1, :2]).all()]
            assert len(under) == 1, o.class_name
            assert m.bounds[0, 2] == pytest.approx(under[0].bounds[1, 2], abs=1e-6)


def test_the_walk_is_a_handheld_path_that_keeps_clear(rooms):
    walk = CFG.room.walk
    for s in rooms:
        eyes = s.camera_poses[:, :3, 3]
        inner, _, _ = room_interior(s.objects[0].asset)
        assert (np.abs(eyes[:, :2]) <= inner - walk.wall_clearance + 0.02).all()  # shake: a few mm
        for o in s.objects[1:4]:
            d, _ = cKDTree(mesh_in_world(o).vertices[:, :2]).query(eyes[:, :2])
            assert d.min() > walk.furniture_clearance - 0.02
        speed = np.linalg.norm(np.diff(eyes[:, :2], axis=0), axis=1) * walk.fps
        assert np.median(speed) == pytest.approx(walk.speed, rel=0.1)
        assert walk.height_min - 0.05 < eyes[:, 2].min() and eyes[:, 2].max() < walk.height_max + 0.05
        # smooth: the view turns at most a few degrees a frame, but it does turn (a person looking around)
        z = s.camera_poses[:, :3, 2]
        turn = np.degrees(np.arccos(np.clip((z[1:] * z[:-1]).sum(1), -1, 1)))
        assert turn.max() < 3.0 and np.degrees(np.arccos(np.clip(z[0] @ z[-1], -1, 1))) > 5.0
        # the hand shakes: the path is not the smooth loop (second differences above the loop's own)
        assert np.linalg.norm(np.diff(eyes, 2, axis=0), axis=1).mean() > 1e-4
        # rotations are rotations
        r = s.camera_poses[:, :3, :3]
        np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=1e-9)


def test_train_and_test_rooms_share_no_shape_and_split_7_7(rooms):
    splits = [s.split for s in rooms]
    assert splits == ["train"] * 7 + ["test"] * 7
    ids = {"train": set(), "test": set()}
    for s in rooms:
        ids[s.split] |= {(o.class_name, o.asset.model_id) for o in s.objects}
    assert ids["train"].isdisjoint(ids["test"])


def test_the_same_seed_gives_the_same_room_and_another_seed_another():
    a, b = compose_scene(CFG, 3, LIB), compose_scene(CFG, 3, LIB)
    np.testing.assert_array_equal(a.camera_poses, b.camera_poses)
    assert [(o.asset.model_id, o.pose.tolist()) for o in a.objects] == [(o.asset.model_id, o.pose.tolist())
                                                                        for o in b.objects]
    other = compose_scene(GeneratorConfig.for_protocol("rgbd-scenes", frames=300, seed=1), 3, LIB)
    assert not np.allclose(other.camera_poses[0], a.camera_poses[0])


def test_a_tiny_room_video_renders_converts_to_v2_and_reads_back(tmp_path):
    from scenegen.layouts import open_dataset

    out, v2 = tmp_path / "rooms", tmp_path / "v2"
    r = run_cli("render", "--protocol", "rgbd-scenes", "--scenes", "2", "--frames", "4", "--width", "64",
                "--height", "48", "--depth-noise", "none", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    header = json.loads((out / "dataset.json").read_text())
    assert header["config"]["protocol"] == "rgbd-scenes" and len(header["classes"]) == 10
    assert header["intrinsics"][0][0] == pytest.approx(570.3 * 64 / 640)  # the Kinect's focal length
    ds = open_dataset(out)
    for scene in ds.scenes():
        inst_class = {o.instance_id: o.class_id for o in scene.objects}
        for i in range(len(scene)):
            f = scene.frame(i)
            # a closed room: every ray meets a surface; only walls beyond the format's 6.55 m have no depth
            assert (f.depth[f.label > 0] > 0).all() and (f.depth > 0).mean() > 0.5
            for inst in np.unique(f.instance):  # label and instance passes agree with scene.json
                assert set(np.unique(f.label[f.instance == inst])) == {inst_class[int(inst)]}
    r = run_cli("convert", str(out), str(v2), "--to", "rgbd-scenes-v2")
    assert r.returncode == 0, r.stderr
    back = open_dataset(v2)
    assert [c["name"] for c in back.classes] == [c["name"] for c in ds.classes] and back.splits == ds.splits
    agree = total = 0
    for name in ds.scene_names():
        for i in range(len(ds.scene(name))):
            a, b = ds.scene(name).frame(i), back.scene(name).frame(i)
            np.testing.assert_allclose(b.depth, a.depth, atol=1e-4)
            seen = b.label != 255
            agree += int((a.label[seen] == b.label[seen]).sum())
            total += int(seen.sum())
    assert total > 0.5 * 2 * 4 * 64 * 48 and agree > 0.9 * total  # the cloud's labels land on the frames'


def test_the_defaults_are_the_protocols_and_a_bad_protocol_is_one_line(tmp_path):
    cfg = GeneratorConfig.for_protocol("rgbd-scenes")
    assert (cfg.scenes, cfg.frames, cfg.render.depth_noise, cfg.render.focal) == (14, 600, "kinect-v1", 570.3)
    assert GeneratorConfig.for_protocol("shapenet-scene") == GeneratorConfig()
    r = run_cli("render", "--protocol", "kitchens", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "--protocol" in r.stderr and "rgbd-scenes" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "x").exists()


def test_the_room_manifest_is_checked_as_the_table_tops_is(tmp_path):
    from scenegen.manifest import ROOMS_PATH, ManifestError, load_manifest

    text = ROOMS_PATH.read_text()
    bad = tmp_path / "rooms.yaml"
    # ShapeNet as a source needs a synset: take the bowl's away
    bad.write_text(text.replace('size: 0.18, synset: "02880940",', "size: 0.18,"))
    with pytest.raises(ManifestError, match="class 'bowl': missing field 'synset'"):
        load_manifest(bad, protocol="rgbd-scenes")
    bad.write_text(text.replace("name: sofa,", "name: couch,"))
    with pytest.raises(ManifestError, match="unknown class name.*sofa"):
        load_manifest(bad, protocol="rgbd-scenes")
    with pytest.raises(ManifestError, match="unknown class name"):  # the room's classes are not the table-tops'
        load_manifest(ROOMS_PATH, protocol="shapenet-scene")
