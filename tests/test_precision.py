"""bf16 autocast for the network, fp32 for everything around it (darnn.device, darnn.inference)."""
import numpy as np
import pytest
import torch

from darnn import device as dev
from darnn.data import Sample
from darnn.inference import frame_logits, recurrent_step
from darnn.models import FCN, RecurrentFCN
from scenegen.errors import UserError


def test_precision_choice(monkeypatch):
    cpu = torch.device("cpu")
    assert dev.pick_precision("fp32", cpu) == "fp32" and dev.pick_precision("bf16", cpu) == "bf16"
    monkeypatch.setattr(dev, "_cpu_has_native_bf16", lambda: True)
    assert dev.pick_precision("auto", cpu) == "bf16"
    monkeypatch.setattr(dev, "_cpu_has_native_bf16", lambda: False)
    assert dev.pick_precision("auto", cpu) == "fp32"
    with pytest.raises(UserError, match="unknown --precision"):
        dev.pick_precision("fp16", cpu)


def _sample(seed: int, h: int = 48, w: int = 64) -> Sample:
    g = torch.Generator().manual_seed(seed)
    depth = 0.8 + 0.1 * torch.rand(h, w, generator=g)
    return Sample(torch.randn(3, h, w, generator=g) * 50, torch.zeros(h, w, dtype=torch.long), depth,
                  torch.zeros(h, w, dtype=torch.long), torch.eye(4, dtype=torch.float64))


def test_bf16_and_fp32_agree_on_a_tiny_network():
    torch.manual_seed(0)
    fcn = FCN(8, 1, 0.125, 16).eval()
    s = _sample(0)
    cpu = torch.device("cpu")
    with torch.no_grad():
        a, b = frame_logits(fcn, s, cpu, "fp32"), frame_logits(fcn, s, cpu, "bf16")
    assert a.dtype == b.dtype == torch.float32
    assert (a - b).abs().max() < 0.05 * a.abs().max()  # bf16 keeps 8 bits of mantissa
    assert (a.argmax(1) == b.argmax(1)).float().mean() > 0.9


def test_cached_casts_give_the_same_bf16_numbers_and_are_made_once_per_block():
    """dev.cached_casts keeps autocast's bf16 weight copies across frames (each frame's autocast context
    would drop them): the same logits as without it, a copy made once per block (a weight changed inside
    the block is not seen there, which is why only inference loops use it), dropped when the block ends."""
    torch.manual_seed(0)
    net = RecurrentFCN(8, 1, 0.125, 16).eval()
    K = torch.tensor([[70.0, 0, 32], [0, 70.0, 24], [0, 0, 1]])
    cpu = torch.device("cpu")

    def video():
        h = w = prev = None
        out = []
        for i in range(3):
            s = _sample(i)
            logits, h, w, _ = recurrent_step(net, s, prev, h, w, K, cpu, "bf16")
            out.append(logits)
            prev = s
        return out

    with torch.no_grad():
        plain = video()
        with dev.cached_casts():
            cached = video()
            assert not torch.is_autocast_enabled("cpu")  # the block itself switches nothing on
            before = frame_logits(net.fcn, _sample(0), cpu, "bf16")
            net.fcn.classifier.weight.mul_(2.0)  # inside the block the frame still sees the bf16 copy made before
            stale = frame_logits(net.fcn, _sample(0), cpu, "bf16")
        after = frame_logits(net.fcn, _sample(0), cpu, "bf16")  # the block ended: copies made anew
    assert all(torch.equal(a, b) for a, b in zip(plain, cached))
    assert torch.equal(before, stale) and not torch.equal(after, before)


def test_under_bf16_the_recurrence_and_association_stay_fp32():
    torch.manual_seed(0)
    net = RecurrentFCN(8, 1, 0.125, 16).eval()
    K = torch.tensor([[70.0, 0, 32], [0, 70.0, 24], [0, 0, 1]])
    cpu = torch.device("cpu")
    with torch.no_grad():
        out = {}
        for precision in ("fp32", "bf16"):
            h = w = prev = None
            for i in range(3):
                s = _sample(i)
                logits, h, w, a = recurrent_step(net, s, prev, h, w, K, cpu, precision)
                prev = s
            assert h.dtype == w.dtype == logits.dtype == torch.float32
            out[precision] = h
    np.testing.assert_allclose(out["bf16"].numpy(), out["fp32"].numpy(), atol=0.05 * float(out["fp32"].abs().max()))


def test_fuse_runs_the_network_at_the_precision_asked_and_else_at_the_trainings(tmp_path, tiny_data):
    """fuse's labeller (darnn.system): bf16 changes the class probabilities a little (the network ran in
    bf16) and fp32 is what an fp32-trained network runs at by default."""
    from darnn.system import _Labeller
    from darnn.train import TrainConfig, train
    from scenegen.layouts import open_dataset

    train(TrainConfig(model="darnn", input="rgbd", width=0.125, dim=16, iterations=2, lr=0.01, checkpoint_every=2,
                      device="cpu", jitter=False, precision="fp32"), tiny_data, tmp_path / "net", progress=False)
    ds = open_dataset(tiny_data)
    scene = ds.scene(ds.scene_names("test")[0])
    cpu = torch.device("cpu")
    probs = {}
    for asked in (None, "fp32", "bf16"):
        lab = _Labeller(str(tmp_path / "net" / "checkpoint.pt"), ds, "frames", cpu, precision=asked)
        assert lab.precision == (asked or "fp32")
        probs[asked] = torch.stack([lab(scene, i, torch.from_numpy(scene.poses[i]), None) for i in range(3)])
    assert probs["bf16"].dtype == torch.float32
    np.testing.assert_array_equal(probs[None].numpy(), probs["fp32"].numpy())
    diff = (probs["bf16"] - probs["fp32"]).abs().max()
    assert 0 < diff < 0.05
