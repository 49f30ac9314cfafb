"""The fused (torch.compile) kernels against the same functions run eagerly, and the fallback."""
import importlib
import math
import warnings

import pytest
import torch

import darnn
from darnn.compiled import Fused
from darnn.kinfu import KinFuConfig, SparseTSDFVolume, TSDFVolume, VolumeConfig
from darnn.kinfu.icp import _frame_rows, _normal_equations
from darnn.kinfu.preprocess import _bilateral, _block_mean, normal_map, vertex_map
from darnn.kinfu.raycast import _bracketed_crossing, _gradient_normals, _trilinear
from darnn.kinfu.volume import _band_block_ids, _fuse_labels_, _project_voxels, _running_average
from darnn.models import daru_update

rc, sp = (importlib.import_module(f"darnn.kinfu.{m}") for m in ("raycast", "sparse"))  # (kinfu's raycast: a function)


def close(a, b, tol=1e-4):
    for x, y in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,)):
        if x.dtype == torch.bool or not x.is_floating_point():
            assert torch.equal(x, y)
        else:
            torch.testing.assert_close(x, y, rtol=tol, atol=tol)


@pytest.fixture(autouse=True)
def _compiled(compiled, monkeypatch):
    """These tests run the kernels compiled, precompiled on disk (the rest of the suite eagerly), also those
    a CPU kernel serves for users; the tests of the CPU kernels switch them back on."""
    monkeypatch.setenv("DARNN_CPU_KERNELS", "0")


@pytest.fixture(scope="module")
def volume():
    torch.manual_seed(0)
    vol = TSDFVolume(VolumeConfig(voxel_size=0.01, dims=(16, 24, 32)), origin=(-0.1, -0.1, 0.3))
    vol.grid[0] = torch.rand(32, 24, 16) * 2 - 1
    return vol


def test_trilinear_equals_grid_sample_inside_and_outside_the_box(volume):
    # points spread over the box and half a box beyond it on every side, where zero padding matters
    pts = volume.origin + (torch.rand(5000, 3) * 2 - 0.5) * (volume.extent - volume.origin)
    ours = _trilinear(volume.grid[0], volume.origin, volume.cfg.voxel_size, list(pts.T))
    torch.testing.assert_close(ours, volume.sample(pts, "tsdf")[:, 0], rtol=1e-5, atol=1e-5)


def test_frame_rows_equal_the_vertex_and_normal_maps():
    torch.manual_seed(3)
    depth = torch.where(torch.rand(30, 40) > 0.2, 0.5 + 0.1 * torch.rand(30, 40), torch.zeros(30, 40))
    K = torch.tensor([[40.0, 0, 19.5], [0, 40.0, 14.5], [0, 0, 1]])
    rows, has_normal = _frame_rows(depth, K)
    verts = vertex_map(depth, K)
    norms = normal_map(verts)
    torch.testing.assert_close(rows, torch.cat([verts.reshape(-1, 3).T, norms.reshape(-1, 3).T]), rtol=1e-5, atol=1e-6)
    assert torch.equal(has_normal, norms.abs().sum(-1).reshape(-1) > 0) and has_normal.any() and not has_normal.all()


def _all_fused() -> set:
    """Every fused kernel of the darnn package (each module imported)."""
    import pkgutil

    found = set()
    for mod in pkgutil.walk_packages(darnn.__path__, "darnn."):
        found |= {v for v in vars(importlib.import_module(mod.name)).values() if isinstance(v, Fused)}
    return found


@pytest.fixture(scope="module")
def sphere():
    """A sparse map (2 classes) of a sphere from 4 views (fused eagerly: the fixture runs before the compiled
    fixture), and rays from one camera to the sphere: origin (3,), unit directions (P, 3), the distance
    to the surface along each (P,)."""
    import numpy as np
    from test_sparse import CENTRE, RADIUS, VS, _fuse_sphere, _views
    from test_kinfu import K, sphere_depth

    vol = SparseTSDFVolume(VolumeConfig(voxel_size=VS, kind="sparse"), num_classes=2)
    _fuse_sphere(vol, _views(4), 2)
    pose = _views(3, elevation=0.3)[1]
    depth = sphere_depth(pose, CENTRE, RADIUS)
    v, u = np.nonzero(depth > 0)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, dtype=np.float64)], -1) @ pose[:3, :3].T
    dist = depth[v, u] * np.linalg.norm(rays, axis=1)
    dirs = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    f = lambda a: torch.from_numpy(np.ascontiguousarray(a)).float()  # noqa: E731
    return vol, f(pose[:3, 3]), f(dirs), f(dist), torch.from_numpy(depth), torch.tensor(K).float(), f(pose)


def _kernel_cases(volume, sphere) -> list:
    """(kernel, arguments) for every fused kernel of the package, on inputs where each does its work."""
    torch.manual_seed(1)
    vs = volume.cfg.voxel_size
    depth = torch.where(torch.rand(30, 40) > 0.2, 0.5 + 0.1 * torch.rand(30, 40), torch.zeros(30, 40))
    K = torch.tensor([[40.0, 0, 19.5], [0, 40.0, 14.5], [0, 0, 1]])
    dirs = torch.nn.functional.normalize(torch.rand(300, 3) + torch.tensor([0, 0, 3.0]), dim=1)
    hint = 0.35 + 0.2 * torch.rand(300)
    cases = [
        (_bilateral, (torch.nn.functional.pad(depth, (2,) * 4), 2, 4.5, 0.03)),
        (_project_voxels, (torch.rand(3, 7) * 0.2 + torch.tensor([[0.0], [0.0], [0.45]]), torch.rand(3, 512) * 0.04,
                           depth, K, True, 0.04)),
        (_running_average, (torch.rand(4000) * 2 - 1, torch.rand(4000) * 60, torch.randint(0, 4000, (900,)),
                            torch.randn(900) * 0.05, 0.04, 50.0)),
        (_bracketed_crossing, (volume.grid[0], volume.origin, vs, torch.zeros(3), dirs, hint)),
        (rc._first_crossing, (volume.grid[0], volume.origin, vs, torch.zeros(3), dirs, hint - 0.04, hint + 0.04, 17)),
        (_frame_rows, (depth, K)),
        (_band_block_ids, (depth, K, torch.eye(4), torch.tensor([-0.3, -0.2, 0.3]), 0.08, 0.04, 8, 6, 5)),
        (_gradient_normals, (volume.grid[0], volume.origin, vs,
                             (volume.origin[:, None] + torch.rand(3, 300) * (volume.extent - volume.origin)[:, None]))),
    ]
    table = torch.cat([torch.rand(3, 1200) + torch.tensor([[0.0], [0.0], [0.5]]),
                       torch.nn.functional.normalize(torch.rand(3, 1200) - 0.5, dim=0)])
    src = table[:3, :900] + 0.003 * torch.randn(3, 900)
    cases.append((_normal_equations, (torch.eye(4), src, table[3:, :900], table, torch.rand(1200) > 0.1, K, 30, 40,
                                      0.02 ** 2, math.cos(math.radians(60)))))
    # the sparse map's kernels, by either block lookup, on rays that meet its sphere
    vol, o, sdirs, dist, sdepth, sK, spose = sphere
    svs = vol.cfg.voxel_size
    surface = (o + dist[:, None] * sdirs).T.contiguous()  # (3, P)
    near = surface + 0.3 * svs * torch.randn(3, surface.shape[1])
    lookups = {"sorted": (vol.index.keys, vol.index.slots), "table": vol.index.table()}
    for kind, args in lookups.items():
        cases += [
            (getattr(rc, f"_bracketed_crossing_{kind}"), (*args, vol.tsdf, svs, o, sdirs, dist + 0.003)),
            (getattr(rc, f"_first_crossing_{kind}"), (*args, vol.tsdf, svs, o, sdirs, dist - 0.04, dist + 0.04, 17)),
            (getattr(rc, f"_gradient_normals_{kind}"), (*args, vol.tsdf, svs, surface)),
            (getattr(sp, f"_corners_{kind}"), (*args, svs, *near)),
        ]
    idx, wgt = sp._corners_table.fn(*lookups["table"], svs, *near)
    bmin, dims = lookups["table"][1], lookups["table"][2]
    cases += [(sp._corner_labels, (vol.probs, idx, wgt)), (sp._band_block_keys, (sdepth, sK, spose, svs, 0.04)),
              (sp._band_box_cells, (sdepth, sK, spose, svs, 0.04, bmin + 1, dims - 2)),  # some samples outside
              (_block_mean, (depth, 0.09)),
              (_fuse_labels_, (torch.rand(4000, 5), torch.randint(0, 3, (4000,)).float(), torch.randperm(4000)[:900],
                               torch.rand(1200, 5), torch.randint(0, 1200, (900,)), "average", 100.0, 5)),
              (_fuse_labels_, (torch.rand(4000, 5), torch.randint(0, 3, (4000,)).float(), torch.randperm(4000)[:900],
                               torch.randint(0, 7, (1200,)), torch.randint(0, 1200, (900,)), "average", 100.0, 5)),  # ids
              (_fuse_labels_, (torch.softmax(torch.randn(4000, 5), 1), torch.randint(0, 3, (4000,)).float(),
                               torch.randperm(4000)[:900], torch.rand(1200, 5), torch.randint(0, 1200, (900,)), "bayes",
                               100.0, 5)),
              (_fuse_labels_, (torch.rand(5, 4000).T, torch.randint(0, 3, (4000,)).float(), torch.randperm(4000)[:900],
                               torch.rand(1200, 5), torch.randint(0, 1200, (900,)), "average", 100.0, 5)),  # the dense grid's
              (sp._block_running_average_, (torch.rand(80 * 512) * 2 - 1, torch.rand(80 * 512) * 60, torch.randperm(80)[:60],
                                            torch.randn(60 * 512) * 0.05, torch.rand(60 * 512) > 0.4, 0.04, 50.0)),
              (sp._voxel_slots, (torch.randperm(80)[:60], torch.randperm(60 * 512)[:5000].sort().values))]
    a, h, x = (torch.randn(2, 8, 12, 10) for _ in range(3))
    w = torch.rand(2, 8, 12, 10) * 5
    h_new = daru_update.FORWARD.fn(a, h, w, x, 1e-6)[0]
    cases += [(daru_update.FORWARD, (a, h, w, x, 1e-6)),
              (daru_update.BACKWARD, (torch.randn_like(a), torch.randn_like(a), a, h, w, x, h_new, 1e-6))]
    assert {f for f, _ in cases} == _all_fused()  # a new kernel gets its case here
    assert (idx >= 0).all() and (wgt > 0).any() and (sp._corner_labels.fn(vol.probs, idx, wgt) >= 0).sum() > 100
    return cases


def _check_against_eager(cases) -> None:
    copies = lambda args: [a.clone() if isinstance(a, torch.Tensor) else a for a in args]  # noqa: E731
    tensors = lambda args: tuple(a for a in args if isinstance(a, torch.Tensor))  # noqa: E731
    for fused, args in cases:
        assert isinstance(fused, Fused) and fused.available
        compiled_args, eager_args = copies(args), copies(args)
        out, expected = fused(*compiled_args), fused.fn(*eager_args)
        if out is None:  # an in-place kernel: what it wrote is its answer
            assert any(not torch.equal(a, b) for a, b in zip(compiled_args, args) if isinstance(a, torch.Tensor))
        else:
            close(out, expected)  # integers and masks equal, floats to rounding
        close(tensors(compiled_args), tensors(eager_args))  # the inputs as the eager function leaves them


def test_every_fused_kernel_equals_its_eager_function(volume, sphere):
    cases = _kernel_cases(volume, sphere)
    _check_against_eager(cases)
    for fused, _ in cases:  # served by a precompiled artifact (floats as 0-d tensors), not just in time
        assert any(fused._precompiled.values()), fused.fn.__qualname__


def test_every_cpu_kernel_equals_its_torch_function(volume, sphere, monkeypatch):
    """The numba kernels (darnn.kinfu.cpu_kernels) that serve CPU calls: the same answers, and no compiled
    kernel loaded or made for them."""
    monkeypatch.setenv("DARNN_CPU_KERNELS", "1")
    monkeypatch.setattr(Fused, "_call_precompiled", lambda *a: pytest.fail("a precompiled kernel served a CPU call"))
    monkeypatch.setattr(torch, "compile", lambda *a, **k: pytest.fail("compiled a kernel a CPU kernel serves"))
    cases = [(f, args) for f, args in _kernel_cases(volume, sphere) if f.cpu is not None]
    # tracking, the pyramid, and the sparse map's allocation, raycast (neighbour table) and labels
    assert {f.fn.__module__.rsplit(".", 1)[1] for f, _ in cases} == {"preprocess", "icp", "raycast", "sparse"}
    assert len(cases) == 10  # the band's box cells: band_box_keys outside Fused (the test below)
    _check_against_eager(cases)


def test_the_band_keys_and_table_writes_of_the_cpu_kernels_equal_the_torch_paths(sphere, monkeypatch):
    """The sparse map's allocation on the CPU (``cpu_kernels.band_box_keys``, ``table_insert``, outside
    ``Fused``): the keys of the band's blocks and the neighbour table's rows as the torch path makes them,
    inside the table's box and with samples outside it (then the sorted path)."""
    import copy

    vol, _, _, _, depth, K, pose = sphere
    _, bmin, dims = vol.index.table()
    answers = {}
    for kernels in ("1", "0"):
        monkeypatch.setenv("DARNN_CPU_KERNELS", kernels)
        v = copy.deepcopy(vol)
        inside = v._band_keys(depth, K, pose)
        v.index._table = (v.index._table[0], bmin + 1, dims - 2)  # a box the band leaves: the sorted keys
        v.index.table()
        beyond = v._band_keys(depth, K, pose)
        # blocks entered one frame later into a table built before them: its in-place writes
        w = copy.deepcopy(vol)
        w.index._table = None
        fresh = w.index.keys[-40:]
        keep = w.index.keys[:-40]
        w.index.keys = keep
        w.index.slots = w.index.slots[:-40]
        w.index.table()
        w.index.insert(fresh)
        assert w.index._table, "the new blocks left the table's box: it was dropped, not written"
        answers[kernels] = (inside, beyond, w.index.table()[0].clone(), w.index.slots.clone())
    (a_in, a_out, a_table, a_slots), (b_in, b_out, b_table, b_slots) = answers["1"], answers["0"]
    assert torch.equal(a_in, b_in) and torch.equal(a_out, b_out) and torch.equal(a_in, a_out) and len(a_in) > 20
    assert torch.equal(a_table, b_table) and torch.equal(a_slots, b_slots) and (a_table >= 0).sum() > 8 * len(vol.index) // 2
    assert torch.equal(a_in, torch.sort(a_in).values)


def test_the_normal_equations_do_not_depend_on_the_thread_count():
    import numba

    from darnn.kinfu import cpu_kernels as ck

    torch.manual_seed(3)
    K = torch.tensor([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    rows, ok = ck.frame_rows(0.8 + 0.1 * torch.rand(48, 64), K)
    src = rows[:3] + 0.002 * torch.randn(3, rows.shape[1])
    pose = torch.eye(4)
    pose[0, 3] = 0.003
    answers = []
    for threads in (1, 2):
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        answers.append(ck.normal_equations(pose, src, rows[3:], rows, ok, K, 48, 64, 0.02 ** 2, 0.9))
    assert torch.equal(answers[0][0], answers[1][0]) and int(answers[0][1]) > 1000


def test_a_sparse_cpu_fuse_imports_no_compiler(tiny_data, tmp_path):
    """Tracking, raycast, allocation, integration and labels on the CPU: numba kernels only, so the warm-up
    of a short video does not pay for importing torch's compiler (torch._dynamo, torch._inductor)."""
    import os
    import subprocess
    import sys

    code = ("import sys\nfrom benchmark.cli import main\nsys.argv = ['darnn-bench'] + sys.argv[1:]\n"
            "try:\n    main()\nfinally:\n    print('compiler', sorted(m for m in ('torch._dynamo', 'torch._inductor') "
            "if m in sys.modules))")
    env = {**os.environ, "DARNN_FUSED": "1", "DARNN_CPU_KERNELS": "1"}
    proc = subprocess.run([sys.executable, "-c", code, "fuse", "--data", str(tiny_data), "--scene", "scene_0001",
                           "--labels", "gt", "--poses", "icp", "--volume", "sparse", "--out", str(tmp_path / "f"),
                           "--no-progress"], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "compiler []" in proc.stdout, proc.stdout[-500:]
    assert (tmp_path / "f" / "stats.json").is_file()


def test_one_precompiled_kernel_serves_every_float_value(tmp_path, monkeypatch):
    """Floats (a truncation, a weight cap) are the kernel's inputs, not constants compiled into it."""
    monkeypatch.setenv("DARNN_KERNEL_CACHE", str(tmp_path))
    fused = Fused(_running_average.fn)
    args = (torch.rand(500) * 2 - 1, torch.rand(500) * 60, torch.randint(0, 500, (200,)), torch.randn(200) * 0.05)
    for trunc, cap in ((0.04, 50.0), (0.013, 7.5), (0.2, 100.0)):
        close(fused(*args, trunc, cap), _running_average.fn(*args, trunc, cap), tol=1e-6)
    assert len(list(tmp_path.rglob("*.bin"))) == 1 and fused._compiled is None  # no just-in-time fallback
    # an int declared dynamic (the samples per ray) is a symbol too; an undeclared one (a radius) a constant
    march = Fused(rc._first_crossing.fn, dynamic=rc._first_crossing.dynamic_ints)
    tsdf = torch.linspace(1, -1, 40)[:, None, None].expand(40, 6, 6).contiguous()  # a plane across z
    dirs = torch.nn.functional.normalize(torch.rand(50, 3) * 0.1 + torch.tensor([0, 0, 1.0]), dim=1)
    for n, vs in ((17, 0.01), (40, 0.004)):
        args = (tsdf, torch.zeros(3), vs, torch.tensor([0.025, 0.025, 0.0]), dirs, torch.zeros(50), torch.full((50,), 9.0), n)
        close(march(*args), rc._first_crossing.fn(*args))
    assert len(list(tmp_path.rglob("*_first_crossing-*.bin"))) == 1 and march._compiled is None
    assert march(*args)[1].all()  # every ray meets the plane
    import darnn.compiled as dc

    k = lambda r: dc.call_key(_bilateral.fn, (torch.zeros(8, 8), r, 4.5, 0.03), {}, ())  # noqa: E731
    assert k(2) != k(1)


def test_a_compiled_kinectfusion_tracks_and_labels_as_the_eager_one(tmp_path, monkeypatch):
    """End to end on a rendered video, tracked by ICP, labels fused: the compiled kernels (with and without
    the CPU kernels, as users run them) and the eager ones give the same trajectory and the same map labels,
    for either volume."""
    from conftest import run_cli
    from darnn.kinfu.trajectory import read_tum
    from darnn.system import fuse_scene

    video = tmp_path / "video"  # (at 64x48 ICP is too poorly posed to compare two runs)
    proc = run_cli("render", "--scenes", "1", "--frames", "6", "--width", "160", "--height", "120", "--no-progress",
                   "--out", str(video))
    assert proc.returncode == 0, proc.stderr
    for kind in ("dense", "sparse"):
        cfg = lambda: KinFuConfig(volume=VolumeConfig(kind=kind, voxel_size=0.01, dims=(128, 128, 128)))  # noqa: E731
        stats, modes = {}, {"cpu kernels": ("1", "1"), "compiled": ("1", "0"), "eager": ("0", "0")}
        for mode, (fused, cpu) in modes.items():
            monkeypatch.setenv("DARNN_FUSED", fused)
            monkeypatch.setenv("DARNN_CPU_KERNELS", cpu)
            stats[mode] = fuse_scene(video, None, tmp_path / kind / mode, cfg(), "gt", progress=False)
        poses = {m: read_tum(tmp_path / kind / m / "trajectory.txt")[1] for m in modes}
        assert stats["eager"]["lost_frames"] == [] and stats["eager"]["ate"]["rmse"] < 0.01  # it tracks
        for m in ("cpu kernels", "compiled"):
            assert len(poses[m]) == len(poses["eager"]) == 6 and abs(poses[m] - poses["eager"]).max() < 1e-4, (kind, m)
            acc = [stats[k]["map_labels_2d"]["pixel_accuracy"] for k in (m, "eager")]
            assert acc[1] > 0.9 and abs(acc[0] - acc[1]) < 0.005, (kind, m, acc)


def test_a_kernel_that_cannot_compile_warns_once_and_runs_eagerly(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(torch, "compile", broken)
    square = Fused(lambda x: x * x)
    with pytest.warns(RuntimeWarning, match="compiled kernel unavailable"):
        assert torch.equal(square(torch.arange(4.0)), torch.arange(4.0) ** 2)
    assert not square.available
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no second warning
        assert torch.equal(square(torch.tensor([3.0])), torch.tensor([9.0]))


def test_darnn_fused_0_switches_compilation_off(monkeypatch):
    monkeypatch.setenv("DARNN_FUSED", "0")
    monkeypatch.setattr(torch, "compile", lambda *a, **k: pytest.fail("compiled although DARNN_FUSED=0"))
    double = Fused(lambda x: 2 * x)
    assert not double.available and torch.equal(double(torch.ones(2)), torch.full((2,), 2.0))


PROBE = """
import hashlib, json, sys, torch
from torch._dynamo.utils import counters
from darnn.kinfu.preprocess import _bilateral
torch.manual_seed(0)
depth = torch.where(torch.rand(30, 40) > 0.2, 0.5 + 0.1 * torch.rand(30, 40), torch.zeros(30, 40))
out = _bilateral(torch.nn.functional.pad(depth, (2,) * 4), 2, 4.5, 0.03)
eager = _bilateral.fn(torch.nn.functional.pad(depth, (2,) * 4), 2, 4.5, 0.03)
print(json.dumps({"traced": counters["stats"]["unique_graphs"], "sha": hashlib.sha256(out.numpy().tobytes()).hexdigest(),
                  "eager_diff": float((out - eager).abs().max())}))
"""


def _probe(cache):
    import json
    import os
    import subprocess
    import sys

    from conftest import ROOT

    proc = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "DARNN_KERNEL_CACHE": str(cache)})
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


def test_a_kernel_is_precompiled_once_and_a_later_process_loads_it_without_tracing(tmp_path):
    first, _ = _probe(tmp_path)
    saved = list(tmp_path.rglob("darnn.kinfu.preprocess._bilateral-*.bin"))
    assert first["traced"] == 1 and len(saved) == 1 and first["eager_diff"] < 1e-5
    second, _ = _probe(tmp_path)
    assert second["traced"] == 0  # loaded: nothing traced or compiled in this process
    assert second["sha"] == first["sha"] and second["eager_diff"] < 1e-5
    saved[0].write_bytes(b"not an artifact")  # a torn file is made again, with a warning
    third, err = _probe(tmp_path)
    assert third["traced"] == 1 and third["sha"] == first["sha"] and "unreadable precompiled kernel" in err
    assert saved[0].stat().st_size > 100


def test_a_call_the_artifact_does_not_fit_gets_an_alternate_then_just_in_time(tmp_path, monkeypatch):
    """A key whose artifact's guards reject a call (here a key too coarse; in KinectFusion a size range
    inductor chose code by) gets a second artifact, saved beside the first, which a later process loads
    and picks by the guards; past MAX_ALTERNATES the just-in-time kernel serves the call."""
    import darnn.compiled as dc

    monkeypatch.setenv("DARNN_KERNEL_CACHE", str(tmp_path))
    monkeypatch.setattr(dc, "call_key", lambda fn, args, kwargs, dynamic=(): "one-key-for-all")  # a key too coarse
    depth = 0.5 + 0.1 * torch.rand(20, 24)
    two, one = (torch.nn.functional.pad(depth, (r,) * 4) for r in (2, 1))  # radius 1: the radius-2 artifact rejects it
    fused = Fused(_bilateral.fn)
    close(fused(two, 2, 4.5, 0.03), _bilateral.fn(two, 2, 4.5, 0.03))
    close(fused(one, 1, 4.5, 0.03), _bilateral.fn(one, 1, 4.5, 0.03))
    assert fused._compiled is None and len(fused._precompiled["one-key-for-all"]) == 2
    assert sorted(p.name.split("-")[-1] for p in tmp_path.rglob("*_bilateral-*.bin")) == ["all.1.bin", "all.bin"]
    later = Fused(_bilateral.fn)  # a later process: both loaded from disk, each call served by the one that fits
    with monkeypatch.context() as m:
        m.setattr(torch, "compile", lambda *a, **k: pytest.fail("compiled although both were saved"))
        for _ in range(2):
            close(later(one, 1, 4.5, 0.03), _bilateral.fn(one, 1, 4.5, 0.03))
            close(later(two, 2, 4.5, 0.03), _bilateral.fn(two, 2, 4.5, 0.03))
    assert len(later._precompiled["one-key-for-all"]) == 2 and later._compiled is None
    monkeypatch.setattr(dc, "MAX_ALTERNATES", 1)
    capped = Fused(_bilateral.fn)
    close(capped(two, 2, 4.5, 0.03), _bilateral.fn(two, 2, 4.5, 0.03))
    close(capped(one, 1, 4.5, 0.03), _bilateral.fn(one, 1, 4.5, 0.03))
    assert capped._compiled is not None and capped.available  # the just-in-time kernel served it


def test_the_key_follows_arguments_and_code():
    import darnn.compiled as dc

    x = torch.zeros(4, 5)
    k = dc.call_key(_bilateral.fn, (x, 2, 4.5, 0.03), {})
    assert k == dc.call_key(_bilateral.fn, (torch.ones(7, 9), 2, 4.5, 0.03), {})  # sizes are dynamic
    for other in [(x, 3, 4.5, 0.03), (x, 2, 5.0, 0.03), (x.double(), 2, 4.5, 0.03), (torch.zeros(1, 5), 2, 4.5, 0.03),
                  (x.T, 2, 4.5, 0.03), (torch.zeros(4), 2, 4.5, 0.03)]:
        assert dc.call_key(_bilateral.fn, other, {}) != k
    assert dc.call_key(_bilateral.fn, (x, object()), {}) is None  # not describable: just in time
    dc.package_digest.cache_clear()
    try:
        real = dc.package_digest()
        dc.package_digest.cache_clear()
        import unittest.mock as um

        with um.patch.object(dc.Path, "read_bytes", lambda self: b"edited"):
            assert dc.package_digest() != real
    finally:
        dc.package_digest.cache_clear()


@pytest.mark.skipif(__import__("platform").machine() not in ("x86_64", "AMD64"), reason="inductor probes x86 ISAs")
def test_the_vector_isa_probe_is_recorded_once_and_then_skipped_while_loading(tmp_path, monkeypatch):
    """Loading a saved kernel makes inductor probe each vector ISA in child processes; once one process
    has seen them all pass (darnn.compiled._record_isas), later ones tell inductor (only while loading),
    and a record made with another compiler, or with an ISA that failed, is not believed."""
    import json

    from torch._inductor import config as inductor_config, cpu_vec_isa

    from darnn import compiled

    monkeypatch.setenv("DARNN_KERNEL_CACHE", str(tmp_path))
    monkeypatch.setattr(inductor_config.cpp, "vec_isa_ok", None)
    compiled._isas_known_good.cache_clear()
    cpu_vec_isa.valid_vec_isa_list()  # what a kernel's load or build runs (cached in the process)
    compiled._record_isas()
    record = json.loads(compiled._isa_record_path().read_text())
    assert record["candidates"] == compiled._isa_candidates() and record["compiler"] == compiled._compiler_identity()
    compiled._isas_known_good.cache_clear()
    if record["valid"] != record["candidates"]:  # a compiler that cannot build one of them: never skipped
        assert not compiled._isas_known_good()
        return
    assert compiled._isas_known_good()
    with compiled._isa_probe_skipped():
        assert inductor_config.cpp.vec_isa_ok is True
    assert inductor_config.cpp.vec_isa_ok is None  # just-in-time compilations keep their cache keys
    for change in ({"compiler": ["/elsewhere/g++", 1, 2]}, {"valid": record["valid"][1:]}):
        compiled._isa_record_path().write_text(json.dumps({**record, **change}))
        compiled._isas_known_good.cache_clear()
        with compiled._isa_probe_skipped():
            assert inductor_config.cpp.vec_isa_ok is None
    compiled._isas_known_good.cache_clear()


def test_the_sparse_cpu_kernel_fuses_the_compiled_paths_map_bit_for_bit(monkeypatch):
    """sparse_kernels.integrate_blocks against the compiled torch path (what runs on CUDA and with the
    Bayesian rule): the same TSDF, weights, probabilities and label weights, bit for bit, from probabilities
    and from class ids, bilinear depth and nearest."""
    import numpy as np
    from test_sparse import CENTRE, RADIUS, VS, _fuse_both_ways, _views
    from test_kinfu import H, W, sphere_depth

    rng = torch.Generator().manual_seed(6)
    frames = []
    for pose in _views(3):
        depth = torch.from_numpy(sphere_depth(pose, CENTRE, RADIUS)).float()
        depth += 0.002 * torch.rand(H, W, generator=rng) * (depth > 0)  # uneven: bilinear and nearest both occur
        probs = torch.softmax(2 * torch.randn(2, H, W, generator=rng), 0)
        frames.append((depth, torch.tensor(pose), probs))
    ids = [(d, p, torch.where(pr[0] > 0.7, 255, pr.argmax(0))) for d, p, pr in frames]
    for cfg, given in ((VolumeConfig(voxel_size=VS, kind="sparse"), frames),
                       (VolumeConfig(voxel_size=VS, kind="sparse", bilinear_depth=False, label_band=0.02), ids)):
        (a, na), (b, nb) = _fuse_both_ways(monkeypatch, cfg, given, 2)
        assert na == nb and a.label_weight.sum() > 1000
        for x, y in ((a.tsdf, b.tsdf), (a.weight, b.weight), (a.probs, b.probs), (a.label_weight, b.label_weight)):
            assert torch.equal(x, y)
    assert np.isfinite(a.tsdf.numpy()).all()
