"""Real-mesh sources: a tiny ShapeNet-layout tree and an --assets-dir folder, made by the tests themselves."""
import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from conftest import run_cli
from scenegen.assets.library import SelectedLibrary, Selection, select_assets
from scenegen.assets.meshfile import AssetLoadError, load_parts
from scenegen.classes import classes
from scenegen.config import AssetConfig
from scenegen.layouts import open_dataset

MUG_SYNSET, CAN_SYNSET = "03797390", "02946921"


def shapenet_model(folder, height, radius, offset, texture=True, drop_texture=False):
    """A Y-up cylinder in ShapeNet's conventions: unit bounding-box diagonal, not centred, OBJ + MTL (+ PNG)."""
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=24)
    m.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # axis along +Y
    m.apply_scale(1.0 / np.linalg.norm(np.ptp(m.bounds, axis=0)))
    m.apply_translation(offset)
    if texture:
        uv = np.random.default_rng(0).uniform(size=(len(m.vertices), 2))
        img = Image.fromarray(np.random.default_rng(1).integers(0, 255, (16, 16, 3), dtype=np.uint8))
        m.visual = trimesh.visual.TextureVisuals(uv=uv, image=img)
    models = folder / "models"
    models.mkdir(parents=True)
    m.export(models / "model_normalized.obj")
    if drop_texture:
        for png in models.glob("*.png"):
            png.unlink()
    return m


@pytest.fixture(scope="module")
def shapenet_tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("shapenet")
    shapenet_model(root / MUG_SYNSET / "a1", 1.0, 0.3, [0.3, 0.2, -0.1])
    shapenet_model(root / MUG_SYNSET / "b2", 0.8, 0.35, [-0.2, 0.4, 0.1], drop_texture=True)
    shapenet_model(root / MUG_SYNSET / "c3", 1.1, 0.25, [0.0, -0.3, 0.2])
    broken = root / MUG_SYNSET / "d4" / "models"
    broken.mkdir(parents=True)
    (broken / "model_normalized.obj").write_text("this is not a mesh\n")
    shapenet_model(root / CAN_SYNSET / "only", 1.0, 0.4, [0.0, 0.0, 0.0])  # one can: cannot be split
    return root


def test_shapenet_model_is_made_upright_and_bottom_centred(shapenet_tree):
    parts = load_parts(shapenet_tree / MUG_SYNSET / "a1" / "models" / "model_normalized.obj", up="y")
    lo, hi = np.min([p.mesh.bounds[0] for p in parts], 0), np.max([p.mesh.bounds[1] for p in parts], 0)
    extent = hi - lo
    assert extent[2] == pytest.approx(extent.max())  # the cylinder's axis now points up
    assert lo[2] == pytest.approx(0.0, abs=1e-9) and np.allclose((lo[:2] + hi[:2]) / 2, 0, atol=1e-9)
    assert parts[0].texture is not None and parts[0].uv.shape == (len(parts[0].mesh.faces), 3, 2)
    assert parts[0].mesh.is_watertight and not parts[0].double_sided


def test_broken_mesh_is_an_asset_load_error(shapenet_tree):
    with pytest.raises(AssetLoadError, match="d4"):
        load_parts(shapenet_tree / MUG_SYNSET / "d4" / "models" / "model_normalized.obj", up="y")


def test_selection_prefers_shapenet_falls_back_and_splits_disjointly(shapenet_tree):
    sel = select_assets(list(classes()), AssetConfig(shapenet_root=str(shapenet_tree)))
    mug, can = sel.classes["mug"], sel.classes["can"]
    assert mug.source == "shapenet" and sorted(mug.train + mug.test) == ["a1", "b2", "c3"]
    assert set(mug.train).isdisjoint(mug.test) and mug.test
    assert can.source == "procedural" and sel.classes["table"].source == "procedural"
    assert [(s["class"], s["model_id"]) for s in sel.skipped] == [("mug", "d4")]
    assert Selection.from_dict(json.loads(json.dumps(sel.to_dict()))).to_dict() == sel.to_dict()


def test_render_with_shapenet_root_places_upright_mugs_that_show_in_labels(tmp_path, shapenet_tree):
    out = tmp_path / "ds"
    proc = run_cli("render", "--scenes", "4", "--frames", "30", "--width", "96", "--height", "72", "--no-progress",
                   "--shapenet-root", str(shapenet_tree), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "mug shapenet (2+1)" in proc.stdout and "1 unusable mesh files skipped" in proc.stdout
    assert "texture material_0.png is missing" in proc.stderr and "skipping" in proc.stderr
    ds = open_dataset(out)
    assert ds.header["assets"]["classes"]["mug"]["source"] == "shapenet"
    sel = Selection.from_dict(ds.header["assets"])
    lib = SelectedLibrary(sel, {c.name: c for c in classes()})
    mugs = 0
    for scene in ds.scenes():
        table_top = None
        for obj in scene.objects:
            asset = lib.load(obj.class_name, obj.model_id)
            mesh = asset.mesh()
            mesh.apply_scale(obj.scale)
            mesh.apply_transform(obj.pose)
            if obj.class_name == "table":
                table_top = mesh.bounds[1, 2]
            if obj.class_name != "mug":
                continue
            mugs += 1
            assert obj.source == "shapenet" and obj.model_id in (sel.classes["mug"].train if scene.split == "train"
                                                                  else sel.classes["mug"].test)
            assert np.ptp(mesh.bounds[:, 2]) == pytest.approx(0.2)  # upright: its height is its longest side
            assert mesh.bounds[0, 2] == pytest.approx(table_top)
            seen = any((scene.frame(i).label == obj.class_id).any() for i in range(len(scene)))
            assert seen, (scene.name, obj.model_id)
    assert mugs >= 2


def test_assets_dir_with_y_up_files(tmp_path):
    root = tmp_path / "meshes"
    for name, h in (("one.ply", 0.9), ("two.stl", 1.2)):
        m = trimesh.creation.box((0.3, h, 0.2))  # tallest along Y
        (root / "bottle").mkdir(parents=True, exist_ok=True)
        m.export(root / "bottle" / name)
    (root / "bottle" / "empty.obj").write_text("")
    sel = select_assets(list(classes()), AssetConfig(assets_dir=str(root), assets_up="y"))
    assert sel.classes["bottle"].source == "folder" and sorted(sel.classes["bottle"].train
                                                               + sel.classes["bottle"].test) == ["one.ply", "two.stl"]
    assert [s["model_id"] for s in sel.skipped] == ["empty.obj"]
    assert set(sel.classes["bottle"].train).isdisjoint(sel.classes["bottle"].test)
    lib = SelectedLibrary(sel, {c.name: c for c in classes()})
    b = lib.load("bottle", "two.stl").bounds
    assert np.ptp(b[:, 2]) == pytest.approx(1.2)  # Y-up made Z-up


def test_class_without_any_source_is_an_error_naming_it(tmp_path):
    from scenegen.manifest import DEFAULT_PATH

    manifest = tmp_path / "m.yaml"
    manifest.write_text(DEFAULT_PATH.read_text().replace(
        "synset: \"02954340\", paper_instances: 23,\n     sources: [shapenet, folder, procedural]",
        "synset: \"02954340\", paper_instances: 23,\n     sources: [shapenet]"))
    import os

    proc = run_cli("render", "--scenes", "1", "--frames", "1", "--width", "64", "--height", "48", "--out",
                   str(tmp_path / "never"), env=dict(os.environ, SCENEGEN_MANIFEST=str(manifest)))
    assert proc.returncode == 2 and "class cap has no usable shapes" in proc.stderr
    assert not (tmp_path / "never").exists()


def test_assets_list_counts_per_class_and_source(shapenet_tree):
    proc = run_cli("assets", "list", "--no-progress", "--shapenet-root", str(shapenet_tree))
    assert proc.returncode == 0, proc.stderr
    rows = {line.split()[0]: line.split()[1:] for line in proc.stdout.splitlines()[1:] if not line.startswith("skip")}
    assert rows["mug"] == ["shapenet", "2", "1", "65"] and rows["table"] == ["procedural", "254", "254", "508"]
    assert "skipped shapenet/mug/d4" in proc.stdout


def test_assets_preview_renders_a_tile_per_instance(tmp_path):
    out = tmp_path / "sheet.png"
    proc = run_cli("assets", "preview", "--out", str(out), "--per-class", "2", "--tile", "48")
    assert proc.returncode == 0, proc.stderr
    sheet = np.asarray(Image.open(out).convert("RGB"))
    assert sheet.shape == (7 * 48, 150 + 2 * 48, 3)
    for row in range(7):
        for col in range(2):
            tile = sheet[row * 48 + 12:(row + 1) * 48, 150 + col * 48:150 + (col + 1) * 48]
            assert (tile.min(axis=-1) < 200).mean() > 0.02, (row, col)  # something other than white background
    bad = run_cli("assets", "preview", "--out", str(tmp_path / "nowhere" / "x.png"))
    assert bad.returncode == 2 and "does not exist" in bad.stderr
