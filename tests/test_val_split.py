"""The validation split (issue 29): scenes of their own after train and test, drawn from object instances of
their own; held out of training on a dataset without one; the validation curve runs on it and says so."""
import json
import shutil

import pytest
import trimesh

from conftest import run_cli, tree_digest
from darnn.train import TrainConfig, train
from scenegen.assets.base import split_ids
from scenegen.assets.library import select_assets
from scenegen.assets.procedural import ProceduralLibrary
from scenegen.classes import classes
from scenegen.config import AssetConfig, GeneratorConfig
from scenegen.dataset import DatasetError
from scenegen.errors import UserError
from scenegen.layouts import DataSpec, open_dataset


def test_id_pools_are_disjoint_and_val_leaves_train_as_it_was():
    ids = [f"m{i}" for i in (4, 0, 3, 1, 2, 6, 5)]
    assert split_ids(ids) == (["m0", "m1", "m2", "m3"], ["m4", "m5", "m6"], [])
    assert split_ids(ids, val=True) == (["m0", "m1", "m2", "m3"], ["m4", "m5"], ["m6"])
    assert split_ids(["a", "b", "c"], val=True) == (["a", "b"], ["c"], [])  # too few for three: val is empty


def test_procedural_val_instances_are_new_and_train_and_test_unchanged():
    lib = ProceduralLibrary()
    for name in ("mug", "cap", "sofa"):
        train, test, val = (lib.model_ids(name, s) for s in ("train", "test", "val"))
        everything = train + test
        assert len(everything) == lib.counts[name] and len(val) == len(test)
        assert not set(val) & set(everything)
        # a val instance is a shape of its own, not a copy of a train or test one
        v = lib.load(name, val[0]).mesh()
        assert all(not (v.extents == lib.load(name, t).mesh().extents).all() for t in (train[0], test[0]))


def test_a_folder_source_needs_three_models_for_val(tmp_path):
    root = tmp_path / "meshes" / "bottle"
    root.mkdir(parents=True)
    for k, h in enumerate((0.9, 1.0)):
        trimesh.creation.box((0.3, 0.2, h)).export(root / f"b{k}.ply")
    cfg = AssetConfig(assets_dir=str(root.parent))
    assert select_assets(list(classes()), cfg).classes["bottle"].source == "folder"
    # two models cannot fill three pools: the manifest's next source (procedural) takes the class
    assert select_assets(list(classes()), cfg, val=True).classes["bottle"].source == "procedural"
    trimesh.creation.box((0.3, 0.2, 1.1)).export(root / "b2.ply")
    chosen = select_assets(list(classes()), cfg, val=True).classes["bottle"]
    assert (chosen.source, chosen.train, chosen.test, chosen.val) == ("folder", ["b0.ply", "b1.ply"], ["b2.ply"], [])
    trimesh.creation.box((0.3, 0.2, 1.2)).export(root / "b3.ply")
    chosen = select_assets(list(classes()), cfg, val=True).classes["bottle"]
    assert (chosen.train, chosen.test, chosen.val) == (["b0.ply", "b1.ply"], ["b2.ply"], ["b3.ply"])


def test_scene_splits_by_index():
    c = GeneratorConfig(scenes=5, val_scenes=2)
    assert [c.split_of(i) for i in range(c.total_scenes)] == ["train"] * 3 + ["test"] * 2 + ["val"] * 2


def test_val_scenes_come_after_the_others_and_leave_them_byte_identical(tmp_path, tiny_data):
    """tiny_data is rendered with --val-scenes 1; the same render without it has the same train and test files,
    and the val scene's objects are instances neither of the other splits uses."""
    header = json.loads((tiny_data / "dataset.json").read_text())
    assert header["splits"] == {"train": ["scene_0000"], "test": ["scene_0001"], "val": ["scene_0002"]}
    assert header["config"]["val_scenes"] == 1
    plain = tmp_path / "plain"
    proc = run_cli("render", "--scenes", "2", "--frames", "6", "--width", "64", "--height", "48", "--no-progress",
                   "--out", str(plain))
    assert proc.returncode == 0, proc.stderr
    assert "val" not in json.loads((plain / "dataset.json").read_text())["splits"]
    for name in ("scene_0000", "scene_0001"):
        assert tree_digest(plain / "scenes" / name) == tree_digest(tiny_data / "scenes" / name)
    pools = header["assets"]["classes"]
    val_scene = json.loads((tiny_data / "scenes" / "scene_0002" / "scene.json").read_text())
    assert val_scene["split"] == "val"
    for o in val_scene["objects"]:
        pool = pools[o["class_name"]]
        assert o["model_id"] in pool["val"] and o["model_id"] not in pool["train"] + pool["test"]
    ds = open_dataset(tiny_data)
    assert ds.scene("scene_0002").split == "val" and ds.scene_names("val") == ["scene_0002"]


def _without_val(src, dst):
    """A copy of a rendered dataset whose val scene is listed as a second training video."""
    shutil.copytree(src, dst)
    header = json.loads((dst / "dataset.json").read_text())
    header["splits"] = {"train": header["splits"]["train"] + header["splits"].pop("val"), "test": header["splits"]["test"]}
    (dst / "dataset.json").write_text(json.dumps(header))
    return dst


def test_a_dataset_without_val_holds_its_last_training_videos_out(tmp_path, tiny_data):
    plain = _without_val(tiny_data, tmp_path / "noval")
    assert open_dataset(plain).splits == {"train": ["scene_0000", "scene_0002"], "test": ["scene_0001"]}
    ds = open_dataset(DataSpec(str(plain), val_from_train=1, frame_step=2, size=(32, 24)))
    assert ds.splits == {"train": ["scene_0000"], "test": ["scene_0001"], "val": ["scene_0002"]}
    assert ds.scene("scene_0002").split == "val" and ds.scene("scene_0000").split == "train"
    assert ds.source["val_from_train"] == ["scene_0002"] and len(ds.scene("scene_0002")) == 3
    # a dataset with a val split keeps it, whatever is asked
    assert open_dataset(DataSpec(str(tiny_data), val_from_train=1)).splits["train"] == ["scene_0000"]
    with pytest.raises(DatasetError, match="2 validation videos from 2 training videos would leave none"):
        open_dataset(DataSpec(str(plain), val_from_train=2))


def test_the_validation_curve_runs_on_val_and_records_it(tmp_path, tiny_data):
    cfg = TrainConfig(model="fcn", input="depth", width=0.125, dim=16, iterations=4, lr=0.01, lr_step=10,
                      checkpoint_every=4, seed=0, device="cpu", val_every=2, val_scenes=1)
    r = train(cfg, tiny_data, tmp_path / "run", progress=False)
    recorded = json.loads((tmp_path / "run" / "train_config.json").read_text())
    assert recorded["validation_split"] == "val" and recorded["validation_scenes"] == ["scene_0002"]
    assert [v["iteration"] for v in r["validation"]] == [2, 4]
    plain = _without_val(tiny_data, tmp_path / "noval")
    with pytest.raises(UserError, match="has no val split for the validation curve"):
        train(cfg, plain, tmp_path / "run2", progress=False)
    r = train(cfg, DataSpec(str(plain), val_from_train=1), tmp_path / "run3", progress=False)
    assert json.loads((tmp_path / "run3" / "train_config.json").read_text())["validation_scenes"] == ["scene_0002"]
    with pytest.raises(UserError, match="never on test"):
        train(TrainConfig(**{**cfg.__dict__, "validation_split": "test"}), tiny_data, tmp_path / "run4", progress=False)
