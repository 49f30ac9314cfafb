import numpy as np
import pytest

from scenegen import format as fmt
from scenegen.config import CameraConfig, GeneratorConfig, RenderConfig


def test_depth_round_trip_is_within_half_a_unit():
    d = np.random.default_rng(0).uniform(0.1, 6.5, size=(48, 64)).astype(np.float32)
    back = fmt.decode_depth(fmt.encode_depth(d))
    assert np.abs(back - d).max() <= 0.5 / fmt.DEPTH_SCALE + 1e-6


def test_depth_encoding_marks_missing_and_out_of_range_as_zero():
    d = np.array([[0.0, np.nan, np.inf, -1.0, 6.6, 1.2345]], dtype=np.float32)
    assert fmt.encode_depth(d).tolist() == [[0, 0, 0, 0, 0, 12345]]


def test_png_round_trip_keeps_dtype(tmp_path):
    for arr in (np.arange(48 * 64, dtype=np.uint16).reshape(48, 64) * 13,
                np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)):
        path = tmp_path / "x.png"
        fmt.write_png(path, arr)
        back = fmt.read_png(path)
        assert back.dtype == arr.dtype and np.array_equal(back, arr)


def test_config_round_trips_through_dict():
    cfg = GeneratorConfig(scenes=7, seed=3, camera=CameraConfig(distance=1.5), render=RenderConfig(width=64, height=48))
    assert GeneratorConfig.from_dict(cfg.to_dict()) == cfg


def test_config_rejects_unknown_fields():
    data = GeneratorConfig().to_dict()
    data["camera"]["zoom"] = 2
    with pytest.raises(ValueError, match="zoom"):
        GeneratorConfig.from_dict(data)


@pytest.mark.parametrize("scenes", [1, 2, 3, 7, 14, 99, 100])
def test_split_is_first_half_train(scenes):
    # the rule docs/commands.md states: the first half, rounded up, trains; the rest tests
    assert GeneratorConfig(scenes=scenes).train_scenes == -(-scenes // 2)


@pytest.mark.parametrize("shape,dtype", [((5, 7), np.uint8), ((5, 7, 3), np.uint8), ((6, 4), np.uint16),
                                         ((3, 9, 4), np.uint8), ((1, 1), np.uint16)])
def test_own_png_encoder_decodes_with_pillow(tmp_path, shape, dtype):
    arr = np.random.default_rng(7).integers(0, np.iinfo(dtype).max, size=shape, dtype=dtype, endpoint=True)
    path = tmp_path / "x.png"
    fmt.write_png(path, arr)
    back = fmt.read_png(path)
    assert back.dtype == dtype and np.array_equal(back, arr)


@pytest.mark.parametrize("deflate,level", [(d, lv) for d, (_, levels) in fmt.DEFLATE.items() for lv in levels])
def test_every_deflate_and_level_is_lossless_for_opencv_and_pillow_and_deterministic(tmp_path, deflate, level):
    from PIL import Image

    rng = np.random.default_rng(level)
    for arr in (rng.integers(0, 65535, (48, 64), dtype=np.uint16, endpoint=True),  # noise: nothing to match
                np.repeat(np.arange(64, dtype=np.uint8)[None, :, None], 48, 0).repeat(3, 2)):  # runs to match
        blob = fmt.encode_png(arr, level, deflate)
        (tmp_path / "x.png").write_bytes(blob)
        assert np.array_equal(fmt.read_png(tmp_path / "x.png"), arr)
        assert np.array_equal(np.asarray(Image.open(tmp_path / "x.png")), arr)
        assert fmt.encode_png(arr, level, deflate) == blob


def test_png_encoder_rejects_what_png_cannot_hold():
    with pytest.raises(ValueError, match="float32"):
        fmt.encode_png(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="2 channels"):
        fmt.encode_png(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(ValueError, match="'isal' at level 4 is not one of isal 0-3, zlib 0-9"):
        fmt.encode_png(np.zeros((4, 4), np.uint8), 4)


# --- the manifest -----------------------------------------------------------------------------------------
from scenegen.manifest import DEFAULT_PATH, ManifestError, load_manifest  # noqa: E402


def test_shipped_manifest_matches_the_protocol():
    m = load_manifest(DEFAULT_PATH).by_name()
    assert [(c.id, c.name) for c in load_manifest(DEFAULT_PATH).classes][:3] == [(0, "background"), (1, "table"),
                                                                                (2, "monitor")]
    assert m["cap"].color == (188, 0, 0) and m["monitor"].size == 0.4 and m["table"].synset == "04379243"
    assert {c: m[c].paper_instances for c in ("bottle", "can", "cap", "keyboard", "monitor", "mug", "table")} == {
        "bottle": 110, "can": 25, "cap": 23, "keyboard": 36, "monitor": 95, "mug": 65, "table": 508}


@pytest.mark.parametrize("edit,message", [
    (lambda t: t.replace("name: cap,", "name: hat,"), "unknown class name (field 'name')"),
    (lambda t: t.replace("size: 0.2, synset: \"02876657\", ", "synset: \"02876657\", "), "class 'bottle': missing field 'size'"),
    (lambda t: t.replace("color: [0, 0, 255]", "color: [0, 0, 256]"), "class 'bottle': field 'color' must be"),
    (lambda t: t.replace("color: [255, 255, 0]", "color: red"), "class 'mug': field 'color'"),
    (lambda t: t.replace("sources: [shapenet, folder, procedural]}\n  - {id: 4", "sources: [web]}\n  - {id: 4"),
     "class 'bottle': field 'sources'"),
    (lambda t: t.replace("{id: 5,", "{id: 4,"), "field 'id' 4 appears twice"),
    (lambda t: t.replace("version: 1", "version: 2"), "version must be 1"),
    (lambda t: t.replace("classes:", "classes: [\n"), "not valid YAML"),
])
def test_broken_manifest_names_the_field(tmp_path, edit, message):
    path = tmp_path / "m.yaml"
    path.write_text(edit(DEFAULT_PATH.read_text()))
    with pytest.raises(ManifestError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        load_manifest(path)
