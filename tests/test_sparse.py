"""The block-sparse TSDF volume against the dense one on analytic shapes, its index, its memory, and a
scene larger than any dense box."""
import numpy as np
import pytest
import torch

from darnn.kinfu import MapFullError, SparseTSDFVolume, TSDFVolume, VolumeConfig, raycast
from darnn.kinfu.semantic import semantic_mesh
from darnn.kinfu.sparse import BLOCK, BlockIndex, pack, sorted_lookup, sparse_trilinear, table_lookup, unpack
from scenegen.errors import UserError
from scenegen.geometry import look_at
from test_kinfu import H, K, W, sphere_depth

VS = 0.01
CENTRE, RADIUS = np.array([0.0, 0.0, 0.0]), 0.25


def _views(n=8, elevation=0.5, distance=1.2):
    return [look_at(np.array([np.cos(a), np.sin(a), elevation]) * distance, CENTRE)
            for a in np.radians(np.arange(0, 360, 360 / n))]


def _fuse_sphere(vol, views, classes=0):
    for pose in views:
        depth = torch.from_numpy(sphere_depth(pose, CENTRE, RADIUS))
        probs = None
        if classes:  # class 1 on the upper half of the image, 0 below
            probs = torch.zeros(classes, H, W)
            probs[1, : H // 2], probs[0, H // 2:] = 1.0, 1.0
        vol.integrate(depth, torch.tensor(K), torch.tensor(pose), probs)


def test_sparse_and_dense_hold_the_same_tsdf_on_shared_voxels():
    # a dense box whose origin is on the world grid of blocks: the same voxels, the same blocks visited
    origin = -BLOCK * VS * 4 * np.ones(3)
    dense = TSDFVolume(VolumeConfig(voxel_size=VS, dims=(64, 64, 64)), origin, num_classes=2)
    sparse = SparseTSDFVolume(VolumeConfig(voxel_size=VS, kind="sparse"), num_classes=2, capacity=8)
    views = _views()
    _fuse_sphere(dense, views, 2)
    _fuse_sphere(sparse, views, 2)
    # every dense voxel the map observed, read from the sparse one at its centre
    idx = torch.nonzero(dense.weight > 0)  # (N, 3) z, y, x
    pts = dense.origin + VS * idx.flip(1).float()
    # (trilinear at a centre: float rounding of the position leaves ~1e-6 of a neighbour in)
    torch.testing.assert_close(sparse.sample(pts, "weight")[:, 0], dense.weight[tuple(idx.T)], atol=1e-3, rtol=0)
    diff = (sparse.sample(pts, "tsdf")[:, 0] - dense.tsdf[tuple(idx.T)]).abs()
    # the same to float rounding, but where that rounding moves a voxel's projection across a pixel boundary
    # at the sphere's silhouette (a few dozen of 76 thousand), where the depth jumps
    assert (diff < 1e-4).float().mean() > 0.999 and diff.max() < 0.1
    # where a label was fused and one class leads (elsewhere ~1e-6 of a neighbour, or float rounding, decides)
    p = dense.probs[(slice(None), *idx.T)]
    labelled = (dense.label_weight[tuple(idx.T)] > 0) & ((p[1] - p[0]).abs() > 0.05)
    assert labelled.sum() > 5000
    torch.testing.assert_close(sparse.labels_at(pts[labelled]), dense.labels_at(pts[labelled]))
    # every class's probability, interpolated between voxels (off-centre points), as the dense grid has it
    # (but at the silhouettes' label band, as for the TSDF); all classes at once as one class at a time
    off = pts[labelled] + 0.3 * VS
    probs = sparse.sample(off, "probs")
    assert ((probs - dense.sample(off, "probs")).abs() < 2e-3).all(1).float().mean() > 0.99
    k, s = sparse.index.keys, sparse.index.slots
    for c in range(2):
        assert torch.equal(probs[:, c], sparse_trilinear(sorted_lookup(k, s), sparse.probs[:, c], VS, list(off.T), 0.0))
    assert sparse.sample(pts, "weight").gt(0).all() and len(idx) > 10000
    # both render the same surface from a new view, and their meshes agree
    pose = torch.tensor(look_at(np.array([0.4, 1.0, 0.6]), CENTRE))
    a = raycast(dense, torch.tensor(K), pose, H, W, fill=True)
    b = raycast(sparse, torch.tensor(K), pose, H, W, fill=True)
    both = a.valid & b.valid
    gap = (a.depth[both] - b.depth[both]).abs()
    assert both.sum() > 0.95 * a.valid.sum() and gap.median() < 1e-5 and gap.max() < 2e-3  # (the silhouette voxels)
    from scipy.spatial import cKDTree

    ma, mb = semantic_mesh(dense), semantic_mesh(sparse)  # one piece; chunk by chunk, seams merged
    assert len(mb.vertices) == len(ma.vertices) > 10000 and len(mb.faces) == len(ma.faces)
    gap = cKDTree(ma.vertices).query(mb.vertices)[0]
    assert np.percentile(gap, 99.5) < 1e-4 and gap.max() < VS / 2  # (the silhouette voxels again)
    # coloured, each vertex by its map's class there: the sparse mesh's pieces all of them
    colours = np.array([[200, 0, 0], [0, 0, 200]], np.uint8)
    for vol in (dense, sparse):
        mesh = semantic_mesh(vol, colours)
        lab = vol.labels_at(torch.from_numpy(np.asarray(mesh.vertices, np.float32))).numpy()
        want = np.where(lab[:, None] >= 0, colours[np.clip(lab, 0, None)], 128)
        assert np.array_equal(np.asarray(mesh.visual.vertex_colors)[:, :3], want)
        assert (lab == 0).mean() > 0.2 and (lab == 1).mean() > 0.2  # both classes on the sphere


def test_blocks_are_allocated_only_near_the_surface_and_memory_follows_it():
    vol = SparseTSDFVolume(VolumeConfig(voxel_size=VS / 2, kind="sparse"))
    _fuse_sphere(vol, _views())
    vs = vol.cfg.voxel_size
    centres = vs * (BLOCK * vol.block_coords().double() + (BLOCK - 1) / 2)
    dist = (np.linalg.norm(centres.numpy() - CENTRE, axis=1) - RADIUS)
    reach = vol.cfg.truncation + np.sqrt(3) * BLOCK * vs / 2 + vs  # the band, a block's half-diagonal, rounding
    assert np.abs(dist).max() < reach
    # the sphere's shell, not its box: a dense grid over the same blocks' bounds holds far more
    lo, hi = vol.block_coords().amin(0), vol.block_coords().amax(0)
    box_blocks = int(torch.prod(hi - lo + 1))
    assert vol.blocks < 0.4 * box_blocks
    assert vol.nbytes <= vol.capacity * vol.bytes_per_block + 16 * vol.blocks


def test_the_index_under_growth_and_neighbouring_keys():
    rng = np.random.default_rng(0)
    coords = torch.from_numpy(rng.integers(-2 ** 19, 2 ** 19, (5000, 3)))
    coords[:100] = torch.tensor([0, 0, 0]) + torch.from_numpy(rng.integers(-1, 2, (100, 3)))  # dense near 0
    assert torch.equal(unpack(pack(coords)), coords)
    keys = torch.unique(pack(coords))
    index = BlockIndex(torch.device("cpu"))
    first = index.insert(keys[::2])
    second = index.insert(keys)  # the first half again: same slots, the rest new
    assert torch.equal(second[::2], first) and len(index) == len(keys)
    assert torch.equal(torch.sort(second).values, torch.arange(len(keys)))
    assert torch.equal(index.lookup(keys), second)
    assert (index.lookup(pack(torch.tensor([[2 ** 19 + 5, 0, 0]]))) == -1).all()
    # the dense table over the blocks near 0 (the far ones make the box too large for it) gives the same
    # slots as the sorted keys: allocated, unallocated inside its box, and outside it on every side
    near = BlockIndex(torch.device("cpu"))
    near_keys = torch.unique(pack(coords[:100]))
    near.insert(near_keys)
    assert near.table() is not None and index.table() is None
    q = torch.from_numpy(rng.integers(-3, 4, (2000, 3)))
    by_sort = sorted_lookup(near.keys, near.slots)(q)
    assert torch.equal(table_lookup(*near.table())(q), by_sort)
    assert (by_sort >= 0).any() and (by_sort < 0).any()
    near.insert(pack(torch.tensor([[3, 3, 3]])))  # a new block outside the old box: the table follows
    assert int(table_lookup(*near.table())(torch.tensor([[3, 3, 3]]))) == len(near) - 1
    # storage grows by doubling and keeps what it held
    vol = SparseTSDFVolume(VolumeConfig(voxel_size=VS, kind="sparse"), capacity=1)
    _fuse_sphere(vol, _views(2))
    before = vol.sample(torch.tensor([[0.0, 0.0, RADIUS]]), "tsdf").clone()
    assert vol.capacity >= vol.blocks > 1
    _fuse_sphere(vol, _views(2, elevation=-0.5))
    after = vol.sample(torch.tensor([[0.0, 0.0, RADIUS]]), "tsdf")
    torch.testing.assert_close(after, before)  # the top was seen only by the first views


def _corners_agree(index: BlockIndex, rng) -> int:
    """The 8 corners of cells everywhere around the blocks, first voxels on and off block boundaries (local
    7 and 0) and outside the table's box, by the neighbour table and by a sorted-key lookup per corner: the
    same storage index and allocation. Returns how many corners were allocated."""
    lo = torch.from_numpy(rng.integers(-45 * BLOCK, 50 * BLOCK, (3, 20000)))
    lo[:, :5000] = BLOCK * torch.div(lo[:, :5000], BLOCK, rounding_mode="floor") + BLOCK - 1
    lo[:, 5000:15000] = torch.from_numpy(rng.integers(-4 * BLOCK, 10 * BLOCK, (3, 10000)))  # near the blocks
    hits = 0
    for (ti, tok), (si, sok) in zip(table_lookup(*index.table()).corners(list(lo)),
                                    sorted_lookup(index.keys, index.slots).corners(list(lo))):
        assert torch.equal(tok, sok) and torch.equal(ti[tok], si[sok])
        hits += int(tok.sum())
    return hits


def test_the_neighbour_table_written_in_place_finds_every_corner_as_the_sorted_keys_do():
    rng = np.random.default_rng(3)
    index = BlockIndex(torch.device("cpu"))
    index.insert(torch.unique(pack(torch.from_numpy(rng.integers(0, 6, (60, 3))))))
    built = index.table()
    assert _corners_agree(index, rng) > 1000
    # new blocks inside the box (its margin included): written in place, no rebuild
    index.insert(torch.unique(pack(torch.from_numpy(rng.integers(-3, 9, (80, 3))))))
    assert index.table()[0] is built[0]
    assert _corners_agree(index, rng) > 1000
    # a block beyond the box: the table is rebuilt around it
    index.insert(pack(torch.tensor([[40, 0, 0]])))
    assert index.table()[0] is not built[0]
    assert int(table_lookup(*index.table())(torch.tensor([[40, 0, 0]]))) == len(index) - 1
    assert _corners_agree(index, rng) > 1000


def test_the_band_blocks_marked_in_the_table_box_are_the_sorted_unique_keys():
    """Integration finds the blocks a frame touches by marking cells of the neighbour table's box; where the
    box holds them all that gives, in the same order, what sorting the samples' keys gives, and a frame
    reaching past the box falls back to the sort."""
    from darnn.kinfu.preprocess import scale_intrinsics
    from darnn.kinfu.sparse import _band_block_keys

    vol = SparseTSDFVolume(VolumeConfig(voxel_size=VS, kind="sparse"))
    views = _views()
    _fuse_sphere(vol, views[:2])
    Ks = scale_intrinsics(torch.tensor(K), 2)
    checked = {"box": 0, "sort": 0}
    for pose in [*views, look_at(np.array([0.0, 3.0, 0.4]), np.array([0.0, 4.0, 0.0]))]:  # the last looks away
        depth = torch.from_numpy(sphere_depth(pose, CENTRE, RADIUS))
        if not (depth > 0).any():  # the sphere out of view: a wall 1 m ahead instead, far outside the box
            depth = torch.ones(H, W)
        d, p = depth[::2, ::2], torch.tensor(pose, dtype=torch.float32)
        keys = _band_block_keys.fn(d, Ks, p, VS, vol.cfg.truncation)
        expect = torch.unique(keys[keys >= 0])
        _, bmin, dims = vol.index.table()
        lo, hi = unpack(expect).amin(0), unpack(expect).amax(0)
        checked["box" if bool(((lo >= bmin) & (hi < bmin + dims)).all()) else "sort"] += 1
        assert torch.equal(vol._band_keys(d, Ks, p), expect)
    assert checked["box"] >= 6 and checked["sort"] == 1


def test_the_table_and_the_sorted_keys_give_the_same_map(monkeypatch):
    """Lookups by the dense table (the default) and by the sorted keys (boxes beyond TABLE_CAP): the same
    fused TSDF, raycast, labels and mesh."""
    views = _views(4)
    maps = []
    for cap in (BlockIndex.TABLE_CAP, 0):
        monkeypatch.setattr(BlockIndex, "TABLE_CAP", cap)
        vol = SparseTSDFVolume(VolumeConfig(voxel_size=VS, kind="sparse"), num_classes=2)
        _fuse_sphere(vol, views, 2)
        assert (vol.index.lookup_args()[0] == "table") == bool(cap)
        pose = torch.tensor(look_at(np.array([0.4, 1.0, 0.6]), CENTRE))
        depth = torch.from_numpy(sphere_depth(pose.numpy(), CENTRE, RADIUS))
        m = raycast(vol, torch.tensor(K), pose, H, W, fill=True)
        maps.append((vol.tsdf, m.depth, m.normals, vol.labels_for_frame(depth, torch.tensor(K), pose),
                     torch.from_numpy(semantic_mesh(vol).vertices)))
    for a, b in zip(*maps):
        assert torch.equal(a, b)
    assert (maps[0][3] >= 0).sum() > 1000


def test_a_scene_larger_than_the_dense_box_maps_whole():
    """Two walls 3 m apart: a 1.28 m dense box holds one at most, the sparse volume both."""
    vol = SparseTSDFVolume(VolumeConfig(voxel_size=0.02, truncation=0.08, kind="sparse"))
    for z_wall, eye in ((1.0, [0.0, 0.0, 0.0]), (-2.0, [0.0, 0.0, -1.0])):
        pose = look_at(np.array(eye), np.array(eye) + np.array([0.0, 0.0, np.sign(z_wall - eye[2])]), up=(0, 1, 0))
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ pose[:3, :3].T
        depth = ((z_wall - pose[2, 3]) / rays[..., 2]).astype(np.float32)
        vol.integrate(torch.from_numpy(depth), torch.tensor(K), torch.tensor(pose))
        m = raycast(vol, torch.tensor(K), torch.tensor(pose), H, W, hint=torch.from_numpy(depth))  # as tracking
        err = (m.vertices[m.valid][:, 2] - z_wall).abs()
        assert m.valid.float().mean() > 0.95 and (err < 0.005).float().mean() > 0.95  # (a voxel off at the frustum's edge)
    assert float(vol.extent[2] - vol.origin[2]) > 3.0


def test_max_blocks_stops_with_a_clear_error():
    vol = SparseTSDFVolume(VolumeConfig(voxel_size=VS, kind="sparse", max_blocks=10))
    with pytest.raises(MapFullError, match="more than --max-blocks 10") as e:
        _fuse_sphere(vol, _views(1))
    assert isinstance(e.value, UserError)


def test_label_fusion_reads_probabilities_in_either_memory_layout_and_class_ids():
    """Class-major (C, H, W) probabilities and pixel-major ones (a permuted (H, W, C) tensor: no copy) fuse
    into the same map, in both volumes and by both rules; and class ids (H, W) (what the ground-truth
    labeller hands over, 255 unlabelled) into the map their one-hot images make."""
    from darnn.kinfu.volume import pixel_major

    rng = torch.Generator().manual_seed(3)
    frames = [(torch.from_numpy(sphere_depth(pose, CENTRE, RADIUS)), torch.tensor(pose),
               torch.softmax(torch.randn(3, H, W, generator=rng), 0)) for pose in _views(3)]
    hwc = frames[0][2].permute(1, 2, 0).contiguous()
    assert pixel_major(hwc.permute(2, 0, 1), torch.device("cpu")).data_ptr() == hwc.data_ptr()  # a view

    def one_hot(ids):
        return torch.stack([(ids == c).float() for c in range(3)])  # 255: all zeros

    origin = -BLOCK * VS * 4 * np.ones(3)
    for rule in ("average", "bayes"):
        for make in (lambda: TSDFVolume(VolumeConfig(voxel_size=VS, dims=(64, 64, 64), label_fusion=rule), origin,
                                        num_classes=3),
                     lambda: SparseTSDFVolume(VolumeConfig(voxel_size=VS, kind="sparse", label_fusion=rule),
                                              num_classes=3)):
            maps = []
            for given in ("class-major", "pixel-major", "ids", "one-hot"):
                vol = make()
                for depth, pose, probs in frames:
                    ids = torch.where(probs[0] > 0.6, 255, probs.argmax(0))  # some pixels unlabelled
                    if given == "pixel-major":
                        probs = probs.permute(1, 2, 0).contiguous().permute(2, 0, 1)
                        assert not probs.is_contiguous()
                    vol.integrate(depth, torch.tensor(K), pose,
                                  {"ids": ids, "one-hot": one_hot(ids)}.get(given, probs))
                maps.append((vol.probs.clone(), vol.label_weight.clone()))
            for a, b in ((0, 1), (2, 3)):
                assert torch.equal(maps[a][0], maps[b][0]) and torch.equal(maps[a][1], maps[b][1])
            assert maps[0][1].sum() > 1000 and not torch.equal(maps[0][0], maps[2][0])


def test_label_fusion_rules_on_known_answers():
    from darnn.kinfu.volume import fuse_labels

    def run(rule, observations, cap=100.0):
        probs, weight = torch.zeros(1, 2), torch.zeros(1)
        for o in observations:
            fuse_labels(probs, weight, torch.tensor([0]), torch.tensor(o, dtype=torch.float32)[None], rule, cap)
        return probs[0], weight[0]

    p, w = run("average", [[0.8, 0.2], [0.2, 0.8]])
    torch.testing.assert_close(p, torch.tensor([0.5, 0.5]))
    assert w == 2
    # Bayes: uniform prior x (0.8, 0.2) = (0.8, 0.2); x (0.6, 0.4) = (0.48, 0.08) / 0.56
    p, _ = run("bayes", [[0.8, 0.2], [0.6, 0.4]])
    torch.testing.assert_close(p, torch.tensor([0.48, 0.08]) / 0.56)
    # an unlabelled pixel (all zeros) leaves a Bayesian voxel as it was; the running mean is diluted
    p, w = run("bayes", [[0.8, 0.2], [0.0, 0.0]])
    torch.testing.assert_close(p, torch.tensor([0.8, 0.2]))
    p, _ = run("average", [[0.8, 0.2], [0.0, 0.0]])
    torch.testing.assert_close(p, torch.tensor([0.4, 0.1]))
    # one confident frame against many mild ones: the product follows the evidence, the mean the majority
    mild = [[0.4, 0.6]] * 9 + [[0.99, 0.01]]  # (2/3)^9 x 99 = 2.6 for class 0; the mean 0.46
    assert run("bayes", mild)[0].argmax() == 0 and run("average", mild)[0].argmax() == 1
    assert run("average", [[1.0, 0.0]] * 5, cap=3.0)[1] == 3  # the weight cap


def test_the_room_video_lands_on_its_walls_and_furniture(tmp_path):
    from benchmark.speed.room import BOXES, ROOM, write_room
    from scenegen.layouts import open_dataset

    ds = open_dataset(write_room(tmp_path / "room", frames=4, width=80, height=60))
    scene = ds.scene("room")
    for i in range(len(scene)):
        f = scene.frame(i)
        v, u = np.mgrid[0:60, 0:80]
        z = f.depth.astype(np.float64)
        cam = np.stack([(u - ds.K[0, 2]) / ds.K[0, 0] * z, (v - ds.K[1, 2]) / ds.K[1, 1] * z, z], -1)
        world = cam.reshape(-1, 3) @ f.pose[:3, :3].T + f.pose[:3, 3]
        lab = f.label.reshape(-1)
        # background on a wall, the floor or the ceiling; each piece of furniture on its box's surface
        lo, hi = ROOM
        wall = np.minimum(np.abs(world - lo), np.abs(world - hi)).min(1)
        assert (z > 0).all() and wall[lab == 0].max() < 1e-3
        for cls, blo, bhi in BOXES:
            p = world[lab == cls]
            out = np.maximum(blo - p, p - bhi).max(1)  # 0 on the surface, < 0 inside
            assert len(p) == 0 or np.abs(out).max() < 1e-3
    assert {c for c, _, _ in BOXES} <= set(np.unique(np.concatenate([scene.label(i).ravel() for i in range(4)])))


def _fuse_both_ways(monkeypatch, cfg, frames, classes):
    """The same frames into two volumes, by the CPU kernel (sparse_kernels) and by the torch path."""
    vols = []
    for kernel in ("1", "0"):
        monkeypatch.setenv("DARNN_CPU_KERNELS", kernel)
        vol = SparseTSDFVolume(cfg, num_classes=classes)
        counts = [vol.integrate(depth, torch.tensor(K), pose, labels) for depth, pose, labels in frames]
        vols.append((vol, counts))
    return vols


@pytest.mark.parametrize("given", ["probabilities", "class ids", "none"])
def test_the_cpu_kernel_fuses_the_torch_paths_map(monkeypatch, given):
    # Against the eager ops (the suite's): the same voxels, weights and labels, the TSDF to float rounding
    # (eager divides by a Python float as a product with its reciprocal); tests/test_compiled.py checks the
    # compiled path, which the kernel matches bit for bit.
    rng = torch.Generator().manual_seed(5)
    frames = []
    for i, pose in enumerate(_views(4)):
        depth = torch.from_numpy(sphere_depth(pose, CENTRE, RADIUS)).float()
        depth[: H // 4, : W // 3] = 0  # a hole
        probs = torch.softmax(torch.randn(3, H, W, generator=rng), 0)
        labels = {"probabilities": probs, "class ids": torch.where(probs[0] > 0.5, 255, probs.argmax(0)),
                  "none": None}[given]
        frames.append((depth, torch.tensor(pose), labels))
    for cfg in (VolumeConfig(voxel_size=VS, kind="sparse"),
                VolumeConfig(voxel_size=0.007, kind="sparse", bilinear_depth=False, label_band=0.01)):
        (a, na), (b, nb) = _fuse_both_ways(monkeypatch, cfg, frames, 0 if given == "none" else 3)
        assert na == nb and min(na) > 1000 and torch.equal(a.index.keys, b.index.keys)
        assert torch.equal(a.weight, b.weight) and (a.tsdf - b.tsdf).abs().max() < 1e-5
        if given != "none":
            assert torch.equal(a.label_weight, b.label_weight) and torch.equal(a.probs, b.probs)
            assert a.label_weight.sum() > 1000
