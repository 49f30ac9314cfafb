"""The fused (torch.compile) kernels against the same functions run eagerly, and the fallback."""
import math
import warnings

import pytest
import torch

from darnn.compiled import Fused
from darnn.kinfu import TSDFVolume, VolumeConfig
from darnn.kinfu.icp import _frame_rows, _normal_equations
from darnn.kinfu.preprocess import _bilateral, normal_map, vertex_map
from darnn.kinfu.raycast import _bracketed_crossing, _gradient_normals, _trilinear
from darnn.kinfu.volume import _band_block_ids, _project_voxels


def close(a, b, tol=1e-4):
    for x, y in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,)):
        if x.dtype == torch.bool or not x.is_floating_point():
            assert torch.equal(x, y)
        else:
            torch.testing.assert_close(x, y, rtol=tol, atol=tol)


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


def test_fused_kinfu_kernels_equal_their_eager_functions(volume):
    torch.manual_seed(1)
    vs = volume.cfg.voxel_size
    depth = torch.where(torch.rand(30, 40) > 0.2, 0.5 + 0.1 * torch.rand(30, 40), torch.zeros(30, 40))
    K = torch.tensor([[40.0, 0, 19.5], [0, 40.0, 14.5], [0, 0, 1]])
    cases = [
        (_bilateral, (torch.nn.functional.pad(depth, (2,) * 4), 2, 4.5, 0.03)),
        (_project_voxels, (torch.rand(3, 7) * 0.2 + torch.tensor([[0.0], [0.0], [0.45]]), torch.rand(3, 512) * 0.04,
                           depth, K, True, 0.04)),
        (_bracketed_crossing, (volume.grid[0], volume.origin, vs, torch.tensor([0.0, 0.0, 0.0]),
                               torch.nn.functional.normalize(torch.rand(300, 3) + torch.tensor([0, 0, 3.0]), dim=1),
                               0.35 + 0.2 * torch.rand(300))),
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
    for fused, args in cases:
        assert isinstance(fused, Fused) and fused.available
        close(fused(*args), fused.fn(*args))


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
