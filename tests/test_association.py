import numpy as np
import torch

from darnn.association import associate, association_quality, carry, relative_pose
from scenegen.geometry import intrinsics_matrix

H, W = 40, 56
K = torch.tensor(intrinsics_matrix(50.0, 50.0, 27.5, 19.5), dtype=torch.float64)


def rot_y(deg):
    a = np.radians(deg)
    return torch.tensor([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]], dtype=torch.float64)


def plane_depth(R_world_from_cam, z_plane=2.0):
    """Depth (H, W) of the world plane z = z_plane seen by a camera at the origin with rotation R."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    rays = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)], -1)
    dz = rays @ R_world_from_cam[2]
    return z_plane / dz


def pose(R):
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R
    return T


def test_pure_rotation_over_a_plane_maps_pixels_by_the_homography():
    R_prev = rot_y(3.0)
    cur_pose, prev_pose = pose(torch.eye(3, dtype=torch.float64)), pose(R_prev)
    d_cur, d_prev = plane_depth(torch.eye(3, dtype=torch.float64)), plane_depth(R_prev)
    a = associate(d_cur[None], d_prev[None], K, relative_pose(prev_pose, cur_pose))
    Hm = K @ R_prev.T @ torch.linalg.inv(K)  # closed form: u_prev ~ K R_prev^T K^-1 u_cur
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    p = torch.stack([u, v, torch.ones_like(u)], -1).reshape(-1, 3) @ Hm.T
    pu, pv = torch.round(p[:, 0] / p[:, 2]).long(), torch.round(p[:, 1] / p[:, 2]).long()
    assert torch.equal(a.u0[0], pu.clamp(-3, W + 2)) and torch.equal(a.v0[0], pv.clamp(-3, H + 2))
    assert (pu < -3).any()  # the rotation moves some pixels out of view: clamped, nothing accepted
    far = (pu < -3) | (pu > W + 2) | (pv < -3) | (pv > H + 2)
    assert (a.count[0][far] == 0).all()
    inside = (a.u0[0] >= 3) & (a.u0[0] < W - 3) & (a.v0[0] >= 3) & (a.v0[0] < H - 3)
    assert inside.sum() > 1000 and (a.count[0][inside] == 49).all()  # the plane passes the depth test


def test_identity_pose_is_identity():
    d = plane_depth(rot_y(20.0))  # a slanted plane
    a = associate(d[None], d[None], K, torch.eye(4, dtype=torch.float64))
    v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    assert torch.equal(a.u0[0], u.reshape(-1)) and torch.equal(a.v0[0], v.reshape(-1))
    h = torch.full((1, 5, H, W), 3.0, dtype=torch.float64)
    hc, wc = carry(a, h, torch.ones_like(h))
    assert torch.allclose(hc, h) and torch.allclose(wc, torch.ones_like(h))
    # on a fronto-parallel plane a varying state is averaged over the whole 7x7 window ...
    flat = torch.full((1, H, W), 2.0, dtype=torch.float64)
    af = associate(flat, flat, K, torch.eye(4, dtype=torch.float64))
    x = torch.rand(1, 1, H, W, dtype=torch.float64)
    box = torch.nn.functional.avg_pool2d(x, 7, stride=1, padding=3)
    hc, _ = carry(af, x, torch.ones_like(x))
    assert torch.allclose(hc[..., 3:-3, 3:-3], box[..., 3:-3, 3:-3])
    # ... while on the slanted one the depth test keeps only the neighbours within 2 cm
    assert (a.count[0].reshape(H, W)[3:-3, 3:-3] < 49).all() and (a.count[0] >= 1).all()


def test_an_occluding_surface_is_rejected():
    d_cur = torch.full((H, W), 2.0, dtype=torch.float64)
    d_prev = d_cur.clone()
    d_prev[10:30, 15:40] = 1.0  # something closer appeared in frame t
    a = associate(d_cur[None], d_prev[None], K, torch.eye(4, dtype=torch.float64))
    count = a.count[0].reshape(H, W)
    assert (count[13:27, 18:37] == 0).all()  # behind the occluder: nothing accepted
    assert (count[3:7, 3:-3] == 49).all()  # far from it: the whole window
    h = torch.rand(1, 2, H, W, dtype=torch.float64)
    hc, wc = carry(a, h, torch.ones_like(h))
    assert (hc[..., 13:27, 18:37] == 0).all() and (wc[..., 13:27, 18:37] == 0).all()  # the paper's zeros


def test_weights_are_clipped_and_gradients_reach_the_states():
    d = torch.full((1, H, W), 2.0, dtype=torch.float64)
    a = associate(d, d, K, torch.eye(4, dtype=torch.float64))
    h = torch.rand(1, 3, H, W, dtype=torch.float64, requires_grad=True)
    w = torch.full((1, 3, H, W), 80.0, dtype=torch.float64, requires_grad=True)
    hc, wc = carry(a, h, w)
    assert torch.allclose(wc, torch.full_like(wc, 50.0))
    (hc.sum()).backward()
    assert h.grad is not None and torch.allclose(h.grad.sum(), torch.tensor(float(H * W * 3), dtype=torch.float64))


def test_batch_equals_one_by_one_and_quality_against_instances():
    R = rot_y(2.0)
    d_cur, d_prev = plane_depth(torch.eye(3, dtype=torch.float64)), plane_depth(R)
    T1 = relative_pose(pose(R), pose(torch.eye(3, dtype=torch.float64)))
    T2 = torch.eye(4, dtype=torch.float64)
    both = associate(torch.stack([d_cur, d_prev]), torch.stack([d_prev, d_prev]), K, torch.stack([T1, T2]))
    one = associate(d_cur[None], d_prev[None], K, T1)
    assert torch.equal(both.valid[:1], one.valid) and torch.equal(both.u0[:1], one.u0)
    same = associate(d_prev[None], d_prev[None], K, T2)
    inst = torch.zeros(1, H, W, dtype=torch.long)
    assert association_quality(same, d_prev[None], inst, inst) == {"associated_fraction": 1.0,
                                                                   "instance_agreement": 1.0}
    assert association_quality(same, d_prev[None], inst, inst + 1)["instance_agreement"] == 0.0
    inst[:, :, W // 2:] = 1  # two instances side by side: only pairs across the border disagree
    q = association_quality(same, d_prev[None], inst, inst)["instance_agreement"]
    assert 0.8 < q < 1.0
    holes = d_prev.clone()
    holes[:, : W // 4] = 0
    assert association_quality(associate(holes[None], d_prev[None], K, T2), holes[None], inst, inst)[
        "associated_fraction"] == 1.0  # pixels without depth are not counted


def test_carry_matches_the_window_average_forward_and_backward():
    # reference: the paper's rule written as 49 gathers, differentiated by autograd
    R = rot_y(3.0)
    a = associate(plane_depth(torch.eye(3, dtype=torch.float64))[None], plane_depth(R)[None], K,
                  relative_pose(pose(R), pose(torch.eye(3, dtype=torch.float64))))
    torch.manual_seed(4)
    h = torch.rand(1, 2, H, W, dtype=torch.float64, requires_grad=True)
    w = (60 * torch.rand(1, 2, H, W, dtype=torch.float64)).requires_grad_()
    idx, valid = a.indices(), a.valid.to(h.dtype)  # (1, N, K)
    count = valid.sum(2).clamp_min(1)

    def reference(s):
        g = s.reshape(1, s.shape[1], -1)[:, :, idx[0]]  # (1, C, N, K)
        return ((g * valid[:, None]).sum(3) / count[:, None]).reshape_as(s)

    hc, wc = carry(a, h, w)
    hr, wr = reference(h), reference(w.clamp(max=50))
    assert torch.allclose(hc, hr) and torch.allclose(wc, wr)
    gh, gw = torch.rand_like(hc), torch.rand_like(wc)
    grads = torch.autograd.grad((hc * gh).sum() + (wc * gw).sum(), (h, w))
    refs = torch.autograd.grad((hr * gh).sum() + (wr * gw).sum(), (h, w))
    assert all(torch.allclose(g, r) for g, r in zip(grads, refs))
    assert (grads[0] != 0).float().mean() > 0.5


def _translated(tx, z=2.5):
    """A fronto-parallel plane at depth z in both frames, the previous camera ``tx`` metres to the right."""
    prev, cur = torch.eye(4, dtype=torch.float64), torch.eye(4, dtype=torch.float64)
    prev[0, 3] = tx
    d = torch.full((1, H, W), z, dtype=torch.float64)
    return d, relative_pose(prev, cur)


def test_a_sideways_step_shifts_every_pixel_by_f_t_over_z():
    d, T = _translated(0.1)  # 50 px * 0.1 m / 2.5 m = 2 px to the left in the previous frame
    a = associate(d, d, K, T)
    v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    assert torch.equal(a.u0[0], (u - 2).reshape(-1)) and torch.equal(a.v0[0], v.reshape(-1))
    count = a.count[0].reshape(H, W)
    assert (count[3:-3, 5:-3] == 49).all()  # a plane at one depth passes the depth test everywhere
    assert (count[:, 0] < count[H // 2, W // 2]).all()  # the left edge's windows reach past the image


def test_per_batch_intrinsics_and_poses_equal_one_by_one():
    K2 = K.clone()
    K2[0, 0] = K2[1, 1] = 100.0  # twice the focal length: twice the shift
    (d1, T1), (d2, T2) = _translated(0.1), _translated(-0.05)
    batch = associate(torch.cat([d1, d2]), torch.cat([d1, d2]), torch.stack([K, K2]), torch.stack([T1, T2]))
    one, two = associate(d1, d1, K, T1), associate(d2, d2, K2, T2)
    assert torch.equal(batch.u0[0], one.u0[0]) and torch.equal(batch.u0[1], two.u0[0])
    assert torch.equal(batch.valid[1], two.valid[0])
    u = torch.arange(W).repeat(H)
    assert torch.equal(two.u0[0], u + 2)  # 100 px * 0.05 m / 2.5 m, to the right


def test_the_depth_difference_guard_accepts_below_and_rejects_above():
    cur = torch.full((1, H, W), 2.0, dtype=torch.float64)
    eye = torch.eye(4, dtype=torch.float64)
    inner = (slice(3, -3), slice(3, -3))
    assert (associate(cur, cur + 0.019, K, eye).count[0].reshape(H, W)[inner] == 49).all()
    assert (associate(cur, cur + 0.021, K, eye).count[0] == 0).all()
    assert (associate(cur, cur + 0.021, K, eye, max_depth_diff=0.05).count[0].reshape(H, W)[inner] == 49).all()


def test_the_cpu_kernels_give_the_torch_paths_results_bit_for_bit(monkeypatch):
    # float32 on the CPU runs association_kernels (projection and window test; carry without autograd); the device-
    # neutral torch path (window views, CSR products) is what CUDA runs and what training differentiates.
    import darnn.association as da

    R = rot_y(2.5)
    step = plane_depth(torch.eye(3, dtype=torch.float64)).float()
    step[10:25, 15:30] = 1.2  # a box in front of the plane: an occluding step edge
    step[30:, :8] = 0  # and a hole
    prev = plane_depth(R).float()
    T = relative_pose(pose(R), pose(torch.eye(3, dtype=torch.float64))).float()
    cur, prv = torch.stack([step, prev]), torch.stack([prev, prev])
    Ts = torch.stack([T, torch.eye(4)])
    a = associate(cur, prv, K.float(), Ts)
    with monkeypatch.context() as torch_path:
        torch_path.setenv("DARNN_CPU_KERNELS", "0")
        ref = associate(cur, prv, K.float(), Ts)
    assert torch.equal(a.valid, ref.valid) and torch.equal(a.u0, ref.u0) and torch.equal(a.v0, ref.v0)
    assert 0 < a.valid.float().mean() < 1 and (a.count[0] == 0).any() and (a.count[1] == 49).any()
    # a larger turn moves some projections more than the window's radius off the image (clamped, rejected)
    T10 = relative_pose(pose(rot_y(10.0)), pose(torch.eye(3, dtype=torch.float64))).float()
    far = associate(step[None], plane_depth(rot_y(10.0)).float()[None], K.float(), T10)
    with monkeypatch.context() as torch_path:
        torch_path.setenv("DARNN_CPU_KERNELS", "0")
        far_ref = associate(step[None], plane_depth(rot_y(10.0)).float()[None], K.float(), T10)
    assert torch.equal(far.valid, far_ref.valid) and torch.equal(far.u0, far_ref.u0) and torch.equal(far.v0, far_ref.v0)
    edge = (far.u0 == -3) | (far.u0 == W + 2)  # the clamp's bounds: more pixels than one column reaching them
    assert int(edge.sum()) > 2 * H and (far.count[edge] == 0).any() and (far.count > 0).any()
    g = torch.Generator().manual_seed(2)
    h = torch.randn(2, 16, H, W, generator=g).contiguous(memory_format=torch.channels_last)
    w = (60 * torch.rand(2, 16, H, W, generator=g)).contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        hk, wk = carry(a, h, w)
        hp, wp = da._carry_products(a, h, w, 50.0)
    assert torch.equal(hk, hp) and torch.equal(wk, wp) and hk.stride() == hp.stride()
    # the kernel sums four neighbours a pass, then the rest one by one: every remainder is exercised
    assert set((a.count[a.count > 0] % 4).tolist()) == {0, 1, 2, 3}
    assert float(wk.max()) <= 50 and torch.equal(hk[0][:, a.count[0].view(H, W) == 0], torch.zeros(16, int((a.count[0] == 0).sum())))
    # with a state that needs gradients, carry keeps the differentiable products
    hg = h.clone().requires_grad_()
    hc, _ = carry(a, hg, w)
    assert hc.requires_grad and torch.equal(hc.detach(), hk)
    # the depth test is strict: a neighbour exactly max_depth_diff away (0.05 m + 0.02 m is exact in
    # float32) is rejected by both paths, one a float32 step nearer is accepted
    near = torch.full((1, H, W), 0.05)
    at = near + torch.tensor(0.02)
    assert torch.equal(at - near, torch.full_like(near, 0.02))
    inside = torch.nextafter(at, near)
    for d_prev, expected in ((at, 0), (inside, 49)):
        got = associate(near, d_prev, K.float(), torch.eye(4))
        with monkeypatch.context() as torch_path:
            torch_path.setenv("DARNN_CPU_KERNELS", "0")
            ref = associate(near, d_prev, K.float(), torch.eye(4))
        assert torch.equal(got.valid, ref.valid) and int(got.count[0, (H // 2) * W + W // 2]) == expected
