import numpy as np
import pytest
import torch

from darnn.models import DARU, FCN, FCN8s, ConvGRU, RecurrentFCN
from darnn.models.daru_update import DARUUpdate
from darnn.models.fcn import Encoder
from darnn.models.layers import BilinearUp, MatmulConv2d, pad_to_multiple


@pytest.mark.parametrize("h,w", [(45, 61), (48, 64), (17, 33)])
def test_output_shapes_for_odd_sizes(h, w):
    torch.manual_seed(0)
    x1, x2 = torch.randn(2, 3, h, w), torch.randn(2, 6, h, w)
    assert FCN(8, 1, 0.125)(x1).shape == (2, 8, h, w)
    assert FCN(8, 2, 0.125)(x2).shape == (2, 8, h, w)
    assert FCN8s(8, 0.125, 256)(x1).shape == (2, 8, h, w)
    net = RecurrentFCN(8, 1, 0.125)
    logits, hs, ws = net.step(x1)
    assert logits.shape == (2, 8, h, w) and hs.shape == (2, 64, *net.pad_shape(h, w)) == ws.shape


def test_padding_is_bottom_right_zeros():
    x = torch.ones(1, 3, 5, 7)
    p, size = pad_to_multiple(x, 4)
    assert p.shape == (1, 3, 8, 8) and size == (5, 7) and p[..., :5, :7].eq(1).all() and p[..., 5:, :].eq(0).all()


def test_double_stream_is_two_single_streams_concatenated():
    torch.manual_seed(1)
    a, b, double = Encoder(1, 0.125), Encoder(1, 0.125), Encoder(2, 0.125)
    double.streams[0].load_state_dict(a.streams[0].state_dict())
    double.streams[1].load_state_dict(b.streams[0].state_dict())
    rgb, depth = torch.randn(1, 3, 32, 48), torch.randn(1, 3, 32, 48)
    c4, c5 = double(torch.cat([rgb, depth], 1))
    a4, a5 = a(rgb)
    b4, b5 = b(depth)
    assert torch.equal(c4, torch.cat([a4, b4], 1)) and torch.equal(c5, torch.cat([a5, b5], 1))
    assert c4.shape[1] == 2 * 64 and c5.shape[-1] == 48 // 16


def test_fixed_bilinear_upsampling_keeps_ramps_and_is_not_trained():
    up = BilinearUp(2, 8)
    assert not list(up.parameters())
    ramp = torch.arange(6.0)[None, None, None, :].expand(1, 2, 6, 6)
    out = up(ramp)
    assert out.shape == (1, 2, 48, 48)
    inner = out[0, 0, 8:-8, 8:-8]
    steps = inner[:, 1:] - inner[:, :-1]
    assert torch.allclose(steps, torch.full_like(steps, 1 / 8), atol=1e-6)  # linear in, linear out
    assert torch.allclose(inner[:, 0], inner[:1, 0].expand(inner.shape[0]))


def test_fixed_upsampling_runs_in_float32_under_autocast():
    """The fixed kernel leaves autocast (oneDNN's bf16 grouped deconvolution was ~10x slower): a bf16 input is
    interpolated in float32, exactly the float32 op on its values; a float32 input gets the op as before."""
    import torch.nn.functional as F

    up = BilinearUp(4, 8)
    x = torch.randn(1, 4, 5, 6).contiguous(memory_format=torch.channels_last)
    ref = F.conv_transpose2d(x, up.weight, stride=8, padding=4, groups=4)
    assert torch.equal(up(x), ref)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = up(x.bfloat16())
    assert out.dtype == torch.float32 and out.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(out, F.conv_transpose2d(x.bfloat16().float(), up.weight, stride=8, padding=4, groups=4))
    learned = BilinearUp(4, 2, learned=True)  # FCN-8s's learned deconvolution stays in autocast's precision
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert learned(x).dtype == torch.bfloat16


def test_fcn8s_fc_layers_run_float32_under_cpu_autocast():
    """Under the CPU's bf16 autocast the VGG16 part runs bf16 and fc6, fc7, score_fr float32 (their weights are
    not cast), with float32 gradients; the logits stay within bf16 rounding of the float32 network's."""
    torch.manual_seed(0)
    m = FCN8s(4, width=0.125, fc_width=64).eval()  # no dropout: the two passes comparable
    seen = {}
    for name, mod in (("conv", m.features), ("fc6", m.fc[0]), ("fc7", m.fc[3]), ("score", m.score_fr)):
        mod.register_forward_hook(lambda _m, _i, out, name=name: seen.__setitem__(
            name, (out["pool5"] if isinstance(out, dict) else out).dtype))
    x = torch.rand(2, 3, 48, 64)
    ref = m(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = m(x)
    assert seen == {"conv": torch.bfloat16, "fc6": torch.float32, "fc7": torch.float32, "score": torch.float32}
    assert (out.float() - ref).abs().max() <= 0.05 * ref.abs().max()
    out.float().square().mean().backward()
    assert m.fc[0].weight.grad.dtype == torch.float32 and m.fc[0].weight.grad.abs().sum() > 0


def test_daru_zero_gate_is_running_mean_of_inputs():
    cell = DARU(4)
    xs = torch.rand(6, 1, 4, 3, 3)
    h = w = torch.zeros(1, 4, 3, 3)
    for t, x in enumerate(xs, start=1):
        h, w = cell(x, h, w)  # identity association: the carried state is the previous one
        assert torch.allclose(h, xs[:t].mean(0), atol=1e-6)
        assert torch.allclose(w, torch.full_like(w, 0.5 * t))


def test_daru_known_answer(compiled):
    """Two steps of the paper's eqs. 2-5 worked by hand. Gate W = [[ln 3, 0 | 0, 0], [0, 0 | 0, ln 3 / 2]]
    ([h~ | x] columns), b = 0.
    Step 1, nothing carried: h = ReLU(x) = (1, 2); w = w_hat = sigmoid(W_x x) = (sigmoid(0), sigmoid(ln 3))
    = (1/2, 3/4).
    Step 2, x = (3, -6): w_hat = (sigmoid(ln 3 * 1), sigmoid(ln 3 / 2 * -6)) = (3/4, 1/28); w = w~ + w_hat =
    (5/4, 11/14); h = ReLU((w~ h~ + w_hat x) / w) = ((1/2 + 9/4) / (5/4), (3/2 - 6/28) / (11/14)) = (11/5, 18/11).
    """
    cell = DARU(2).double()
    ln3 = float(np.log(3.0))
    with torch.no_grad():
        cell.gate.weight.copy_(torch.tensor([[ln3, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, ln3 / 2]],
                                            dtype=torch.float64).reshape(2, 4, 1, 1))
        cell.gate.bias.zero_()
    col = lambda *v: torch.tensor(v, dtype=torch.float64).reshape(1, 2, 1, 1)  # noqa: E731
    for fused in (None, False):  # the compiled kernels and the eager ops
        cell.fused = fused
        h, w = cell(col(1.0, 2.0), None, None)
        torch.testing.assert_close(h, col(1.0, 2.0), rtol=1e-12, atol=0)
        torch.testing.assert_close(w, col(0.5, 0.75), rtol=1e-12, atol=0)
        h, w = cell(col(3.0, -6.0), h, w)
        torch.testing.assert_close(w, col(5 / 4, 11 / 14), rtol=1e-12, atol=0)
        torch.testing.assert_close(h, col(11 / 5, 18 / 11), rtol=1e-12, atol=0)


def test_daru_first_step_with_nothing_carried_is_safe_and_is_relu_of_input():
    cell = DARU(3)
    x = torch.randn(2, 3, 4, 4)
    h, w = cell(x, torch.zeros_like(x), torch.zeros_like(x))
    assert torch.isfinite(h).all() and torch.allclose(h, torch.relu(x))


def test_daru_and_gru_gradients_in_float64(compiled):
    torch.manual_seed(2)
    fused, eager = DARU(2).double(), DARU(2).double()
    fused.fused, eager.fused = True, False  # both implementations of the elementwise update
    for cell in (fused, eager, ConvGRU(2).double(), ConvGRU(2, scale=3.0).double()):
        for p in cell.parameters():
            p.data.normal_(0, 0.5)
        x = torch.randn(1, 2, 3, 3, dtype=torch.float64, requires_grad=True)  # both sides of the ReLU
        h = torch.rand(1, 2, 3, 3, dtype=torch.float64, requires_grad=True)
        w = torch.rand(1, 2, 3, 3, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda a, b, c: cell(a, b, c), (x, h, w))
        # and with respect to the gate parameters, through the hand-written backward
        params = [p.detach().clone().requires_grad_() for p in cell.parameters()]
        names = [n for n, _ in cell.named_parameters()]
        assert torch.autograd.gradcheck(
            lambda *ps: torch.func.functional_call(cell, dict(zip(names, ps)), (x, h, w)), tuple(params))


def test_gru_scale_is_the_textbook_cell_on_scaled_inputs_and_state():
    """ConvGRU(s)(x, h) = s * ConvGRU(1)(x / s, h / s) with the same weights: the state lives in x's units."""
    torch.manual_seed(5)
    plain, scaled = ConvGRU(3).double(), ConvGRU(3, scale=7.0).double()
    scaled.load_state_dict(plain.state_dict())
    x, h = torch.randn(2, 3, 5, 4, dtype=torch.float64) * 40, torch.randn(2, 3, 5, 4, dtype=torch.float64) * 40
    out, _ = scaled(x, h, None)
    ref, _ = plain(x / 7.0, h / 7.0, None)
    torch.testing.assert_close(out, 7.0 * ref)
    with pytest.raises(ValueError, match="scale"):
        ConvGRU(3, scale=0.0)


def test_gru_identity_start_known_answers():
    """start_as_identity: candidate n = s tanh(x / s), z = sigmoid(bias): a running mean at bias 0, x at a large one."""
    torch.manual_seed(6)
    cell = ConvGRU(4, scale=20.0).double()
    x, h = torch.rand(1, 4, 6, 5, dtype=torch.float64) * 100, torch.rand(1, 4, 6, 5, dtype=torch.float64) * 100
    cell.start_as_identity(0.0)
    n = 20.0 * torch.tanh(x / 20.0)
    torch.testing.assert_close(cell(x, h, None)[0], (h + n) / 2)
    torch.testing.assert_close(cell(x, None, None)[0], n / 2)  # first frame: nothing carried
    cell.start_as_identity(40.0)
    torch.testing.assert_close(cell(x, h, None)[0], n)
    wide = ConvGRU(4, scale=1e6).double()
    wide.start_as_identity(40.0)
    torch.testing.assert_close(wide(x, h, None)[0], x)  # |x| << s: a pass-through of x


def test_daru_fused_kernels_equal_eager_ops(compiled):
    """The compiled update and the hand-written eager one: same states, same gradients, channels-last."""
    torch.manual_seed(4)
    cl = torch.channels_last
    a, h, x = (torch.randn(2, 8, 12, 10).contiguous(memory_format=cl) for _ in range(3))
    w = torch.rand(2, 8, 12, 10).mul(5).contiguous(memory_format=cl)
    g_h, g_w = torch.randn(2, 8, 12, 10), torch.randn(2, 8, 12, 10)  # gradients arrive contiguous
    for use_w in (True, False):  # a clip's last w output gets no gradient (None, not zeros)
        results = []
        for fused in (True, False):
            inputs = [t.clone().requires_grad_() for t in (a, h, w, x)]
            outs = DARUUpdate.apply(*inputs, 1e-6, fused)
            assert all(o.is_contiguous(memory_format=cl) for o in outs)
            grads = torch.autograd.grad(outs if use_w else outs[:1], inputs, (g_h, g_w) if use_w else (g_h,))
            results.append(list(outs) + list(grads))
        assert (results[0][0] == 0).any() and (results[0][0] > 0).any()  # both sides of the ReLU
        for f, e in zip(*results):
            torch.testing.assert_close(f, e, rtol=1e-5, atol=1e-5)


def test_daru_none_states_equal_zero_states():
    torch.manual_seed(3)
    cell = DARU(3).double()
    for p in cell.parameters():
        p.data.normal_(0, 0.5)
    x = torch.randn(2, 3, 4, 4, dtype=torch.float64)
    out = []
    for states in ((None, None), (torch.zeros_like(x), torch.zeros_like(x))):
        cell.zero_grad()
        h, w = cell(x, *states)
        (h.square().sum() + w.sum()).backward()
        out.append((h, w, cell.gate.weight.grad.clone(), cell.gate.bias.grad.clone()))
    for a, b in zip(*out):
        assert torch.allclose(a, b, atol=1e-12)


@pytest.mark.parametrize("cin,cout,k,p,h,w", [(5, 7, 7, 3, 4, 5), (3, 4, 3, 0, 6, 9), (2, 3, 1, 0, 2, 3)])
def test_matmul_conv_equals_conv2d_forward_and_gradients(cin, cout, k, p, h, w):
    """FCN-8s's fc6 as unfold + matmul: the same function and gradients as nn.Conv2d, in float64."""
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(cin, cout, k, padding=p).double()
    mm = MatmulConv2d(cin, cout, k, padding=p).double()
    mm.load_state_dict(conv.state_dict())  # same parameters, same keys
    x = torch.randn(2, cin, h, w, dtype=torch.float64, requires_grad=True)
    x2 = x.detach().clone().requires_grad_()
    y, y2 = conv(x), mm(x2)
    assert y2.shape == y.shape
    torch.testing.assert_close(y2, y, rtol=1e-12, atol=1e-12)
    g = torch.randn_like(y)
    y.backward(g)
    y2.backward(g)
    torch.testing.assert_close(x2.grad, x.grad, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(mm.weight.grad, conv.weight.grad, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(mm.bias.grad, conv.bias.grad, rtol=1e-12, atol=1e-12)


def test_matmul_conv_refuses_strides_it_does_not_compute():
    with pytest.raises(ValueError, match="stride 1"):
        MatmulConv2d(3, 4, 3, stride=2)
    with pytest.raises(ValueError, match="numeric zero padding"):
        MatmulConv2d(3, 4, 3, padding="same")


def test_fcn8s_fc6_loads_a_conv2d_state_dict():
    """The fc6 swap keeps FCN-8s's state dict: a model saved before it loads and gives the same logits."""
    torch.manual_seed(0)
    m = FCN8s(4, width=0.125, fc_width=64).eval()
    ref = torch.nn.Conv2d(m.fc[0].in_channels, m.fc[0].out_channels, 7, padding=3)
    ref.load_state_dict(m.fc[0].state_dict())
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        f = m.features(x)["pool5"]
        torch.testing.assert_close(m.fc[0](f), ref(f), rtol=1e-5, atol=1e-5)


def test_networks_are_built_channels_last_but_fcn8s_and_compute_the_same():
    """build_model makes the conv weights NHWC (faster on the CPU) except FCN-8s's; the logits equal those of
    the same weights in NCHW to float rounding."""
    import copy

    from darnn.train import TrainConfig, build_model

    torch.manual_seed(0)
    x = torch.randn(1, 3, 48, 64)
    for kind in ("fcn", "darnn", "fcn8s"):
        model = build_model(TrainConfig(model=kind, input="rgb", width=0.125, dim=16), 5).eval()
        convs = [m for m in model.modules() if type(m) is torch.nn.Conv2d]
        nhwc = [m.weight.is_contiguous(memory_format=torch.channels_last) and not m.weight.is_contiguous()
                for m in convs if m.weight.shape[-1] > 1]  # (1x1 kernels are both)
        assert all(nhwc) if kind != "fcn8s" else not any(nhwc), kind
        nchw = copy.deepcopy(model).to(memory_format=torch.contiguous_format)
        with torch.no_grad():
            a = model(x) if kind != "darnn" else model.step(x)[0]
            b = nchw(x) if kind != "darnn" else nchw.step(x)[0]
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
