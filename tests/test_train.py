"""Training and evaluating real (tiny) networks on a real (tiny) rendered dataset."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from conftest import BENCH, ROOT
from darnn.evaluate import evaluate, iou_from_predictions
from darnn.train import TrainConfig, sgd, train
from scenegen.errors import UserError


def tiny(model, **kw):
    base = dict(model=model, input="rgb", width=0.125, dim=16, iterations=30, lr=0.02, lr_step=1000,
                checkpoint_every=10, device="cpu", jitter=False)
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("model,inp", [("fcn", "depth"), ("darnn", "rgbd")])
def test_training_lowers_the_loss(tmp_path, tiny_data, model, inp):
    r = train(tiny(model, input=inp, iterations=40), tiny_data, tmp_path / "run", progress=False)
    first, last = np.mean(r["losses"][:5]), np.mean(r["losses"][-5:])
    assert last < 0.8 * first, (first, last)


@pytest.mark.parametrize("model", ["gru", "darnn"])
def test_resume_continues_to_the_same_weights(tmp_path, tiny_data, model):
    full = train(tiny(model, iterations=20), tiny_data, tmp_path / "full", progress=False)
    part = train(tiny(model, iterations=20), tiny_data, tmp_path / "part", progress=False, stop_at=10)
    assert torch.load(tmp_path / "part" / "checkpoint.pt", weights_only=False)["iteration"] == 10
    resumed = train(tiny(model, iterations=20), tiny_data, tmp_path / "part", resume=True, progress=False)
    assert part["losses"] == full["losses"][:10] and resumed["losses"] == full["losses"]
    a = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "part" / "checkpoint.pt", weights_only=False)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(UserError, match="other settings"):
        train(tiny(model, iterations=30), tiny_data, tmp_path / "part", resume=True, progress=False)


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, tiny_data):
    out = tmp_path / "run"
    with pytest.raises(UserError, match="non-finite loss .* the last good checkpoint is"):
        train(tiny("fcn", iterations=50, lr=1e12, checkpoint_every=1), tiny_data, out, progress=False)
    ck = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ck["iteration"] == len(ck["losses"]) >= 1 and np.isfinite(ck["losses"]).all()


def test_evaluation_matches_saved_predictions_and_reports_association(tmp_path, tiny_data):
    train(tiny("darnn", iterations=10), tiny_data, tmp_path / "run", progress=False)
    r = evaluate(tmp_path / "run" / "checkpoint.pt", tiny_data, tmp_path / "eval", save_predictions=True,
                 device="cpu", progress=False)
    assert r["frames"] == 6 and np.sum(r["confusion_matrix"]) == 6 * 64 * 48
    again = iou_from_predictions(tmp_path / "eval" / "predictions", tiny_data)
    assert again == r["per_class_iou"]
    assert 0.5 < r["association"]["associated_fraction"] <= 1.0 and r["association"]["instance_agreement"] > 0.9


def test_variants_in_one_pass_equal_separate_evaluations(tmp_path, tiny_data):
    from darnn.evaluate import evaluate_variants
    from darnn.inference import Variant
    from scenegen.layouts import open_dataset

    train(tiny("darnn", iterations=10), tiny_data, tmp_path / "run", progress=False)
    ck = tmp_path / "run" / "checkpoint.pt"
    ds = open_dataset(tiny_data)
    # poses off by 1 cm more each frame: another association, so the variants' states must stay apart
    shifted = {}
    for name in ds.scene_names("test"):
        p = ds.scene(name).poses.copy()
        p[:, 0, 3] += 0.01 * np.arange(len(p))
        shifted[name] = p
    joint = evaluate_variants(ck, tiny_data, {"gt": Variant(), "none": Variant(carry=False),
                                              "shifted": Variant(poses=shifted)}, device="cpu", progress=False,
                              prediction_dirs={"gt": tmp_path / "pred"})
    alone = {"gt": evaluate(ck, tiny_data, device="cpu", progress=False),
             "none": evaluate(ck, tiny_data, device="cpu", progress=False, carry_states=False),
             "shifted": evaluate(ck, tiny_data, device="cpu", progress=False, poses=shifted)}
    for k, r in alone.items():
        assert joint[k]["scene_confusion_matrices"] == r["scene_confusion_matrices"], k
        assert joint[k].get("association") == r.get("association") and joint[k]["poses"] == r["poses"], k
    assert "association" not in joint["none"]
    assert joint["shifted"]["association"] != joint["gt"]["association"]
    assert iou_from_predictions(tmp_path / "pred", tiny_data) == joint["gt"]["per_class_iou"]


def test_bad_settings_are_user_errors(tmp_path, tiny_data):
    with pytest.raises(UserError, match="unknown model"):
        train(tiny("lstm"), tiny_data, tmp_path / "x", progress=False)
    with pytest.raises(UserError, match="fcn8s is single-stream"):
        train(tiny("fcn8s", input="rgbd"), tiny_data, tmp_path / "x", progress=False)
    with pytest.raises(UserError, match="darnn has no GRU"):
        train(tiny("darnn", gru_start="identity"), tiny_data, tmp_path / "x", progress=False)
    with pytest.raises(UserError, match="unknown gru_start"):
        train(tiny("gru", gru_start="zeros"), tiny_data, tmp_path / "x", progress=False)
    with pytest.raises(UserError, match="gru_scale must be positive"):
        train(tiny("gru", gru_scale=-1.0), tiny_data, tmp_path / "x", progress=False)
    proc = subprocess.run([*BENCH, "train", "--data",
                           str(tmp_path / "none"), "--out", str(tmp_path / "o"), "--no-progress"],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2 and "none does not exist" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    proc = subprocess.run([*BENCH, "train", "--data",
                           str(tiny_data), "--out", str(tmp_path / "o"), "--clip-length", "0", "--no-progress"],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.strip().endswith("clip_length must be positive, got 0")
    assert not (tmp_path / "o").exists()


def test_validation_curve_is_the_val_videos_mean_iou_and_is_saved(tmp_path, tiny_data):
    import json

    r = train(tiny("darnn", iterations=10, val_every=5, val_scenes=1), tiny_data, tmp_path / "run", progress=False)
    assert [v["iteration"] for v in r["validation"]] == [5, 10]
    saved = json.loads((tmp_path / "run" / "losses.json").read_text())
    assert saved == {"loss": r["losses"], "validation": r["validation"]}
    # the last point is the final network on the first val video: what evaluate says of it
    first = [s for s in json.loads((tiny_data / "dataset.json").read_text())["splits"]["val"]][:1]
    ev = evaluate(tmp_path / "run" / "checkpoint.pt", tiny_data, device="cpu", progress=False, scenes=first)
    assert r["validation"][-1]["mean_iou"] == pytest.approx(ev["mean_iou"], abs=1e-12)
    assert list(ev["scene_confusion_matrices"]) == first and np.sum(ev["scene_confusion_matrices"][first[0]]) == 6 * 64 * 48


def test_training_records_the_backbone_checksum_and_the_precision(tmp_path, tiny_data):
    import json

    import h5py

    import hashlib

    from darnn.models.vgg import VGG16_BLOCKS

    path, c = tmp_path / "vgg.weights.h5", 3
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        for b, block in enumerate(VGG16_BLOCKS, start=1):
            for j, out in enumerate(block):
                g = f.create_group(f"block{b}/layers/conv2d{'' if j == 0 else f'_{j}'}/vars")
                g["0"], g["1"] = rng.normal(0, 0.02, (3, 3, c, out)).astype(np.float32), np.zeros(out, np.float32)
                c = out
    r = train(tiny("fcn", width=1.0, iterations=2, backbone_weights=str(path), precision="fp32"), tiny_data,
              tmp_path / "run", progress=False)
    saved = json.loads((tmp_path / "run" / "train_config.json").read_text())
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    assert saved["backbone_sha256"] == r["backbone_sha256"] == sha and saved["precision"] == "fp32"


def test_recurrent_model_started_from_a_trained_fcn(tmp_path, tiny_data):
    """--init-from: DA-RNN's FCN part is the trained FCN; DA-RU's first frame (zero gate, no carried state) then
    labels exactly as that FCN does, since the embedding is non-negative (ReLU) and the first h is ReLU(x)."""
    from darnn.data import load_sample
    from darnn.train import build_model, init_from_fcn, load_checkpoint
    from scenegen.layouts import open_dataset

    train(tiny("fcn", iterations=8), tiny_data, tmp_path / "fcn", progress=False)
    fcn, _ = load_checkpoint(tmp_path / "fcn" / "checkpoint.pt", "cpu")
    cfg = tiny("darnn", init_from=str(tmp_path / "fcn" / "checkpoint.pt"))
    ds = open_dataset(tiny_data)
    darnn = build_model(cfg, len(ds.classes))
    init_from_fcn(darnn, cfg, len(ds.classes), torch.device("cpu"))
    darnn.eval()
    x = load_sample(ds, ds.scene(ds.scene_names("test")[0]), 0, "rgb").x[None]
    with torch.no_grad():
        logits, _, _ = darnn.step(x)
        torch.testing.assert_close(logits, fcn(x), rtol=1e-5, atol=1e-5)
    # GRU-RNN with the identity start and an update gate near 1 is that FCN too (s large: tanh is linear)
    cfg_gru = tiny("gru", init_from=cfg.init_from, gru_scale=1e5, gru_start="identity", gru_update_bias=40.0)
    gru = build_model(cfg_gru, len(ds.classes))
    init_from_fcn(gru, cfg_gru, len(ds.classes), torch.device("cpu"))
    with torch.no_grad():
        torch.testing.assert_close(gru.eval().step(x)[0], fcn(x), rtol=1e-4, atol=1e-4)
    r = train(tiny("darnn", iterations=1, init_from=str(tmp_path / "fcn" / "checkpoint.pt")), tiny_data,
              tmp_path / "darnn", progress=False)
    fresh = train(tiny("darnn", iterations=1), tiny_data, tmp_path / "fresh", progress=False)
    assert r["losses"][0] < fresh["losses"][0]  # the same first clip: the trained FCN's loss is the lower
    import json
    saved = json.loads((tmp_path / "darnn" / "train_config.json").read_text())
    assert saved["init_from"].endswith("checkpoint.pt") and len(saved["init_sha256"]) == 64
    model, loaded = load_checkpoint(tmp_path / "darnn" / "checkpoint.pt", "cpu")  # needs no FCN file any more
    assert loaded.init_from is None
    with pytest.raises(UserError, match="needs an fcn on depth"):
        train(tiny("darnn", input="depth", init_from=str(tmp_path / "fcn" / "checkpoint.pt")), tiny_data,
              tmp_path / "x", progress=False)
    with pytest.raises(UserError, match="no checkpoint at"):
        train(tiny("darnn", init_from=str(tmp_path / "missing.pt")), tiny_data, tmp_path / "y", progress=False)
    with pytest.raises(UserError, match="fcn is not one"):
        train(tiny("fcn", init_from=str(tmp_path / "fcn" / "checkpoint.pt")), tiny_data, tmp_path / "z", progress=False)


def test_training_writes_tensorboard_events_when_tensorboard_is_installed(tmp_path, tiny_data):
    pytest.importorskip("tensorboard", reason="tensorboard (the optional extra) is not installed")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    # with a validation curve the label pictures come with it (steps 3, 6), not with the checkpoints (2, 4, 6)
    train(tiny("darnn", iterations=6, checkpoint_every=2, val_every=3, val_scenes=1), tiny_data, tmp_path / "run",
          progress=False)
    events = EventAccumulator(str(tmp_path / "run" / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    tags = events.Tags()
    assert {"train/loss", "train/lr", "val/mean_iou"} <= set(tags["scalars"])
    losses = json.loads((tmp_path / "run" / "losses.json").read_text())
    assert [e.value for e in events.Scalars("train/loss")] == pytest.approx(losses["loss"])
    assert [e.step for e in events.Scalars("val/mean_iou")] == [3, 6]
    assert [e.value for e in events.Scalars("val/mean_iou")] == pytest.approx([v["mean_iou"] for v in losses["validation"]])
    assert "labels/frame0" in tags["images"] and [e.step for e in events.Images("labels/frame0")] == [3, 6]
    img = events.Images("labels/frame0")[0]
    assert (img.width, img.height) == (64, 96)  # ground truth above the prediction
    train(tiny("fcn", iterations=4, checkpoint_every=2), tiny_data, tmp_path / "noval", progress=False)
    events = EventAccumulator(str(tmp_path / "noval" / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    assert [e.step for e in events.Images("labels/frame0")] == [2, 4]  # no validation: at the checkpoints


def test_without_tensorboard_training_says_so_once(tmp_path, monkeypatch, caplog):
    import darnn.tblog as tblog

    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # what a missing package looks like
    monkeypatch.setattr(tblog, "_warned", False)
    with caplog.at_level("WARNING", logger="darnn"):
        logs = [tblog.TrainLog(tmp_path / f"run{k}") for k in range(2)]
    assert not any(log.enabled for log in logs) and not (tmp_path / "run0" / "tensorboard").exists()
    assert [r.getMessage() for r in caplog.records].count(
        "tensorboard is not installed: not writing TensorBoard logs (pip install -e '.[tensorboard]')") == 1


def test_class_weights_known_answer():
    from darnn.data import class_weights

    class Scene:  # two 2x2 label frames: class 0 in both, 1 in the first, 2 in the second, 3 nowhere
        frames = [np.array([[0, 0], [0, 1]], np.uint8), np.array([[0, 0], [2, 2]], np.uint8)]

        def __len__(self):
            return 2

        def label(self, i):
            return self.frames[i]

    class Data:
        classes = [{"name": str(c)} for c in range(4)]

        def scene_names(self, split):
            return ["a"]

        def scene(self, name):
            return Scene()

    # frequencies over the frames each class appears in: 5/8, 1/4, 2/4; median 1/2
    assert class_weights(Data(), 1.0) == pytest.approx([0.8, 2.0, 1.0, 1.0])
    assert class_weights(Data(), 0.5) == pytest.approx([0.8 ** 0.5, 2.0 ** 0.5, 1.0, 1.0])
    assert class_weights(Data(), 0.0) == [1.0] * 4


def test_class_weighted_training_records_its_weights(tmp_path, tiny_data):
    from scenegen.layouts import open_dataset

    plain = train(tiny("fcn", iterations=3), tiny_data, tmp_path / "plain", progress=False)
    zero = train(tiny("fcn", iterations=3, class_weight_power=0.0), tiny_data, tmp_path / "zero", progress=False)
    weighted = train(tiny("fcn", iterations=3, class_weight_power=1.0), tiny_data, tmp_path / "w", progress=False)
    assert zero["losses"] == plain["losses"]  # power 0 is the paper's loss, bit for bit
    assert weighted["losses"][0] != plain["losses"][0]  # same weights and frame, another loss
    saved = json.loads((tmp_path / "w" / "train_config.json").read_text())
    # the rule the docs state, counted here from the train split's label frames: median frequency over
    # frequency, a class's frequency its pixels over the pixels of the frames it appears in
    ds = open_dataset(tiny_data)
    n = len(ds.classes)
    pixels, seen = np.zeros(n), np.zeros(n)
    for name in ds.scene_names("train"):
        for i in range(len(ds.scene(name))):
            label = ds.scene(name).label(i)
            for c in np.unique(label):
                pixels[c] += (label == c).sum()
                seen[c] += label.size
    freq = pixels[pixels > 0] / seen[pixels > 0]
    want = np.ones(n)
    want[pixels > 0] = np.median(freq) / freq
    assert saved["class_weights"] == pytest.approx(want.tolist())
    assert max(saved["class_weights"]) > 1.5 * min(saved["class_weights"])
    with pytest.raises(UserError, match="class_weight_power must be >= 0"):
        train(tiny("fcn", class_weight_power=-1.0), tiny_data, tmp_path / "x", progress=False)


def test_fused_sgd_steps_equal_the_plain_optimiser_bit_for_bit():
    """darnn.train.sgd's fused kernel is a speed change only: the same weights as torch's default SGD."""
    torch.manual_seed(0)
    a = [torch.nn.Parameter(torch.randn(50, 33)), torch.nn.Parameter(torch.randn(7))]
    b = [torch.nn.Parameter(p.detach().clone()) for p in a]
    start = a[0].detach().clone()
    fused = sgd(a, 1e-3, 0.9, 5e-4)
    assert fused.defaults["fused"]  # torch has the CPU kernel: the comparison below is not plain vs plain
    plain = torch.optim.SGD(b, lr=1e-3, momentum=0.9, weight_decay=5e-4)
    for _ in range(4):
        for pa, pb in zip(a, b):
            pa.grad = torch.randn_like(pa)
            pb.grad = pa.grad.clone()
        fused.step()
        plain.step()
    assert all(torch.equal(pa, pb) for pa, pb in zip(a, b))
    assert not torch.equal(a[0], start)


def test_evaluate_from_the_command_line_on_the_train_split_saves_its_predictions(tmp_path, tiny_data):
    from conftest import run_bench
    from scenegen import format as fmt
    from scenegen.layouts import open_dataset

    train(tiny("fcn", iterations=4), tiny_data, tmp_path / "run", progress=False)
    out = tmp_path / "eval"
    proc = run_bench("evaluate", "--checkpoint", str(tmp_path / "run" / "checkpoint.pt"), "--data", str(tiny_data),
                     "--out", str(out), "--split", "train", "--save-predictions", "--device", "cpu", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    ds = open_dataset(tiny_data)
    train_scenes = ds.scene_names("train")
    assert sorted(p.name for p in (out / "predictions").iterdir()) == sorted(train_scenes)
    # IoU counted here from the saved PNGs and the labels: TP / (TP + FP + FN) per class
    n = len(ds.classes)
    tp, fp, fn = np.zeros(n), np.zeros(n), np.zeros(n)
    frames = 0
    for name in train_scenes:
        for i in range(len(ds.scene(name))):
            truth, pred = ds.scene(name).label(i), fmt.read_png(out / "predictions" / name / f"{i:06d}.png")
            frames += 1
            for c in range(n):
                tp[c] += ((truth == c) & (pred == c)).sum()
                fp[c] += ((truth != c) & (pred == c)).sum()
                fn[c] += ((truth == c) & (pred != c)).sum()
    assert metrics["frames"] == frames
    for c, cls in enumerate(ds.classes):
        union = tp[c] + fp[c] + fn[c]
        got = metrics["per_class_iou"][cls["name"]]
        assert (got is None) if union == 0 else got == pytest.approx(tp[c] / union)
    # --size and --frame-step: the view a preset reads the data through (every 2nd frame at 32x24)
    view = tmp_path / "view"
    proc = run_bench("evaluate", "--checkpoint", str(tmp_path / "run" / "checkpoint.pt"), "--data", str(tiny_data),
                     "--out", str(view), "--split", "train", "--size", "32x24", "--frame-step", "2",
                     "--save-predictions", "--device", "cpu", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((view / "metrics.json").read_text())["frames"] == sum(
        (len(ds.scene(n)) + 1) // 2 for n in train_scenes)
    some = next((view / "predictions" / train_scenes[0]).iterdir())
    assert fmt.read_png(some).shape == (24, 32)
    bad = run_bench("evaluate", "--checkpoint", str(tmp_path / "run" / "checkpoint.pt"), "--data", str(tiny_data),
                    "--out", str(tmp_path / "bad"), "--size", "32", "--no-progress")
    assert bad.returncode == 2 and "--size" in bad.stderr and not (tmp_path / "bad").exists()
