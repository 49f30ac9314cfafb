"""bf16 against fp32: the same network trained on the same schedule in both precisions, both evaluated on
the same test videos (paired bootstrap of the mean-IoU difference), and the training-step time ratio
measured with the two precisions' steps interleaved on the same frames. With a checkpoint
(``run_inference``), inference only: that network evaluated in both precisions (the same videos, paired)
and its forward pass timed in both, interleaved."""
from __future__ import annotations

import json
import statistics
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from scenegen.dataset import Dataset
from scenegen.layouts import open_dataset

from darnn.data import TrainSampler, load_sample
from darnn.device import pick_device, pick_precision
from darnn.evaluate import evaluate
from darnn.inference import frame_logits
from darnn.metrics import paired_bootstrap
from darnn.train import RECURRENT, TrainConfig, build_model, clip_loss, load_checkpoint, sgd, train

from .timing import interleaved, round_ratios
from ..render import render


@dataclass
class PrecisionConfig:
    scenes: int = 20  # rendered when no dataset is given (half train, half test)
    frames: int = 10
    width: int = 160
    height: int = 120
    model: str = "fcn"
    input: str = "depth"
    iterations: int = 300
    lr: float = 1e-3
    vgg_width: float = 1.0
    backbone: str | None = "hed"
    timing_steps: int = 7
    device: str = "auto"


def _train_config(cfg: PrecisionConfig, precision: str) -> TrainConfig:
    return TrainConfig(model=cfg.model, input=cfg.input, width=cfg.vgg_width, iterations=cfg.iterations, lr=cfg.lr,
                       lr_step=max(1, cfg.iterations * 3 // 4), checkpoint_every=cfg.iterations, device=cfg.device,
                       backbone_weights=cfg.backbone, precision=precision, jitter=False)


def _step(cfg: PrecisionConfig, precision: str, ds: Dataset, clip, device):
    tc = _train_config(cfg, precision)
    model = build_model(tc, len(ds.classes)).to(device)
    opt = sgd(model.parameters(), 1e-6, 0.9, 0.0)  # the optimiser darnn.train uses
    K = torch.as_tensor(ds.K, dtype=torch.float32)

    def step():
        loss = clip_loss(model, clip, K, device, cfg.model in RECURRENT, precision)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return step


def run(cfg: PrecisionConfig, data: Path | None, out: Path, progress: bool = True) -> dict:
    device = pick_device(cfg.device)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="darnn-precision-") as tmp:
        if data is None:
            data = Path(tmp) / "data"
            render(data, cfg.scenes, cfg.frames, (cfg.width, cfg.height), progress=progress)
        ds = open_dataset(data)
        scenes = ds.scene_names("test")
        evals, seconds = {}, {}
        for precision in ("fp32", "bf16"):
            tr = train(_train_config(cfg, precision), data, out / precision, progress=progress)
            seconds[precision] = tr["seconds"]
            evals[precision] = evaluate(out / precision / "checkpoint.pt", data, None, "test", False, cfg.device,
                                        progress, scenes=scenes, precision=precision)
        clip = TrainSampler(ds, cfg.input, 3 if cfg.model in RECURRENT else 1, 0, jitter=False).batch()[0]
        times = interleaved({p: _step(cfg, p, ds, clip, device) for p in ("fp32", "bf16")}, cfg.timing_steps)
    mats = {p: [evals[p]["scene_confusion_matrices"][s] for s in scenes] for p in evals}
    diff = paired_bootstrap(np.asarray(mats["bf16"]), np.asarray(mats["fp32"]))
    ratio = round_ratios(times["fp32"], times["bf16"])
    result = {
        "config": asdict(cfg), "device": str(device), "torch_threads": torch.get_num_threads(),
        "mean_iou": {p: e["mean_iou"] for p, e in evals.items()}, "bf16_minus_fp32": diff,
        "within_1_point": abs(diff["difference"]) <= 0.01,
        "train_seconds": seconds, "step_seconds": {p: statistics.median(t) for p, t in times.items()},
        "bf16_speedup": ratio["median"], "bf16_speedup_range": ratio["range"],
        "eval_frames_per_second": {p: e["frames_per_second"] for p, e in evals.items()},
    }
    (out / "precision.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def run_inference(cfg: PrecisionConfig, checkpoint: Path, data, out: Path, progress: bool = True) -> dict:
    """A trained network (``checkpoint``) on ``data``'s test split in fp32 and in bf16: mean IoU of each, their
    paired difference over the test videos, evaluation frames/s, and one frame's forward pass (the network
    alone: the FCN, or DA-RNN's step from zero states) timed in both, interleaved. ``data``: a folder or a
    ``DataSpec`` (the view a preset read it through). ``cfg``: timing_steps, device."""
    device = pick_device(cfg.device)
    out.mkdir(parents=True, exist_ok=True)
    model, tc = load_checkpoint(checkpoint, cfg.device)
    ds = open_dataset(data)
    scenes = ds.scene_names("test")
    evals = {p: evaluate(checkpoint, ds, None, "test", False, cfg.device, progress, scenes=scenes, precision=p)
             for p in ("fp32", "bf16")}
    scene = ds.scene(scenes[0])
    sample = load_sample(ds, scene, 0, tc.input)
    with torch.no_grad():
        times = interleaved({p: (lambda p=p: frame_logits(model, sample, device, p)) for p in ("fp32", "bf16")},
                            cfg.timing_steps)
    mats = {p: [evals[p]["scene_confusion_matrices"][s] for s in scenes] for p in evals}
    diff = paired_bootstrap(np.asarray(mats["bf16"]), np.asarray(mats["fp32"]))
    ratio = round_ratios(times["fp32"], times["bf16"])
    result = {
        "mode": "inference", "checkpoint": str(checkpoint),
        "data": data.to_dict() if hasattr(data, "to_dict") else str(data),
        "network": {"model": tc.model, "input": tc.input, "vgg_width": tc.width, "trained_precision": tc.precision},
        "size": [ds.width, ds.height], "config": asdict(cfg), "device": str(device),
        "native_bf16": pick_precision("auto", device) == "bf16",  # else oneDNN emulates it (slower)
        "torch_threads": torch.get_num_threads(),
        "mean_iou": {p: e["mean_iou"] for p, e in evals.items()}, "bf16_minus_fp32": diff,
        "within_1_point": abs(diff["difference"]) <= 0.01,
        "forward_seconds": {p: statistics.median(t) for p, t in times.items()},
        "bf16_speedup": ratio["median"], "bf16_speedup_range": ratio["range"],
        "eval_frames_per_second": {p: e["frames_per_second"] for p, e in evals.items()},
    }
    (out / "precision.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def report(result: dict) -> str:
    if result.get("mode") == "inference":
        return _report_inference(result)
    c, d = result["config"], result["bf16_minus_fp32"]
    return "\n".join([
        f"bf16 vs fp32: {c['model']}-{c['input']}, VGG width {c['vgg_width']}, {c['iterations']} iterations, "
        f"{result['device']} ({result['torch_threads']} threads)",
        f"  test mean IoU fp32 {100 * result['mean_iou']['fp32']:.1f}, bf16 {100 * result['mean_iou']['bf16']:.1f}: "
        f"bf16 - fp32 {100 * d['difference']:+.1f} [{100 * d['low']:+.1f}, {100 * d['high']:+.1f}] over {d['videos']} "
        f"test videos ({'within' if result['within_1_point'] else 'NOT within'} 1 point)",
        f"  training step fp32 {result['step_seconds']['fp32']:.3f} s, bf16 {result['step_seconds']['bf16']:.3f} s: "
        f"bf16 speed-up x{result['bf16_speedup']:.2f} (rounds {result['bf16_speedup_range'][0]:.2f}-"
        f"{result['bf16_speedup_range'][1]:.2f}); evaluation fp32 {result['eval_frames_per_second']['fp32']:.1f}, "
        f"bf16 {result['eval_frames_per_second']['bf16']:.1f} frames/s"])


def _report_inference(result: dict) -> str:
    n, d = result["network"], result["bf16_minus_fp32"]
    return "\n".join([
        f"bf16 vs fp32 inference: {n['model']}-{n['input']} (trained {n['trained_precision']}), VGG width "
        f"{n['vgg_width']}, {result['size'][0]}x{result['size'][1]}, {result['device']} ({result['torch_threads']} threads, "
        f"bf16 {'native' if result['native_bf16'] else 'emulated'})",
        f"  test mean IoU fp32 {100 * result['mean_iou']['fp32']:.1f}, bf16 {100 * result['mean_iou']['bf16']:.1f}: "
        f"bf16 - fp32 {100 * d['difference']:+.2f} [{100 * d['low']:+.2f}, {100 * d['high']:+.2f}] over {d['videos']} "
        f"test videos ({'within' if result['within_1_point'] else 'NOT within'} 1 point)",
        f"  forward pass fp32 {1000 * result['forward_seconds']['fp32']:.1f} ms, bf16 "
        f"{1000 * result['forward_seconds']['bf16']:.1f} ms: bf16 speed-up x{result['bf16_speedup']:.2f} (rounds "
        f"{result['bf16_speedup_range'][0]:.2f}-{result['bf16_speedup_range'][1]:.2f}); evaluation fp32 "
        f"{result['eval_frames_per_second']['fp32']:.1f}, bf16 {result['eval_frames_per_second']['bf16']:.1f} frames/s"])
