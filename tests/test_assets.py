import numpy as np
import pytest

from scenegen.assets import ProceduralLibrary
from scenegen.assets.procedural import FAMILIES, INSTANCE_COUNTS


@pytest.mark.parametrize("cls", sorted(FAMILIES))
def test_procedural_family_is_deterministic_valid_and_varied(cls):
    a, b = ProceduralLibrary(), ProceduralLibrary()
    one = a.load(cls, f"{cls}_0001")
    again = b.load(cls, f"{cls}_0001")
    other = a.load(cls, f"{cls}_0002")
    assert np.array_equal(one.mesh().vertices, again.mesh().vertices)
    assert one.mesh().vertices.shape != other.mesh().vertices.shape or \
        not np.allclose(one.mesh().vertices, other.mesh().vertices)
    for part in one.parts:
        assert part.mesh.is_watertight and part.mesh.is_winding_consistent and part.mesh.volume > 0
    lo, hi = one.bounds
    from scenegen.classes import class_spec
    from scenegen.manifest import KNOWN_CLASSES

    spec = class_spec(cls, "shapenet-scene" if cls in KNOWN_CLASSES else "rgbd-scenes")
    real = 7.5 if cls == "background" else spec.size  # a room: 6.5-8.5 m across (its manifest size is unused)
    for i in range(10):  # built near real-world size, in metres (the composer then scales exactly)
        size = np.ptp(a.load(cls, f"{cls}_{i:04d}").bounds, axis=0).max()
        assert 0.4 * real < size < 2.5 * real
    assert lo[2] == pytest.approx(0.0, abs=1e-12)  # origin at the bottom centre
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-12)


def test_train_and_test_pools_are_disjoint_and_cover_the_paper_counts():
    lib = ProceduralLibrary()
    for cls, n in INSTANCE_COUNTS.items():
        train, test = set(lib.model_ids(cls, "train")), set(lib.model_ids(cls, "test"))
        assert train.isdisjoint(test) and len(train) + len(test) == n and test


def test_unknown_model_id_is_an_error():
    with pytest.raises(KeyError, match="mug_0001"):
        ProceduralLibrary().load("bottle", "mug_0001")


def test_textured_parts_have_uvs_per_corner_and_an_image():
    lib = ProceduralLibrary()
    textured = [(a.class_name, p) for c in FAMILIES for i in range(8) for a in [lib.load(c, f"{c}_{i:04d}")]
                for p in a.parts if p.texture is not None]
    assert {c for c, _ in textured} >= {"bottle", "can", "table"}
    for _, p in textured:
        assert p.uv.shape == (len(p.mesh.faces), 3, 2) and np.isfinite(p.uv).all()
        assert p.texture.dtype == np.uint8 and p.texture.ndim == 3 and p.texture.shape[2] == 3
        assert p.uv[..., 1].min() >= -1e-9 and p.uv[..., 1].max() <= 1 + 1e-9


def test_cylindrical_uv_has_no_seam_jump():
    import trimesh

    from scenegen.assets.texture import cylindrical_uv

    uv = cylindrical_uv(trimesh.creation.cylinder(radius=1.0, height=1.0, sections=16))
    assert (np.ptp(uv[..., 0], axis=1) < 0.5).all()  # no face spans the texture the long way round
