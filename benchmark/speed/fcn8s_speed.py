"""FCN-8s's training step as the code runs it against the step before its two speed changes, in one run.

Before: fc6 (7x7, 512 -> 4096 channels over pool5's few positions) as ``nn.Conv2d`` and torch's default
(foreach) SGD. Now: fc6 as ``darnn.models.layers.MatmulConv2d`` and ``darnn.train.sgd`` (fused). Both
models hold the same weights; their steps alternate and the ratio is the median of the rounds' ratios.
"""
from __future__ import annotations

import copy
import json
import statistics
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from scenegen.allocator import retain_freed_memory
from darnn.data import TrainSampler
from darnn.device import pick_device
from darnn.train import TrainConfig, build_model, sgd

from .darnn_speed import _train_step
from .timing import interleaved, round_ratios
from ..render import render


@dataclass
class Fcn8sSpeedConfig:
    width: int = 160  # image size (the cpu preset's)
    height: int = 120
    vgg_width: float = 1.0
    steps: int = 5  # timed rounds of each variant (after one warm-up)
    device: str = "auto"


def _before(model: torch.nn.Module) -> torch.nn.Module:
    """``model`` (an FCN8s) with fc6 swapped back to ``nn.Conv2d``, the same weights (a deep copy)."""
    old = copy.deepcopy(model)
    mm = old.fc[0]
    conv = torch.nn.Conv2d(mm.in_channels, mm.out_channels, mm.kernel_size, padding=mm.padding)
    conv.load_state_dict(mm.state_dict())
    old.fc[0] = conv.to(mm.weight.device)
    return old


def run(cfg: Fcn8sSpeedConfig, out: Path | None = None) -> dict:
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    device = pick_device(cfg.device)
    if device.type == "cpu":
        retain_freed_memory()  # as darnn.train does
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory(prefix="darnn-bench-") as tmp:
        ds = render(Path(tmp) / "data", 2, 2, (cfg.width, cfg.height))
        K = torch.as_tensor(ds.K, dtype=torch.float32)
        frame = TrainSampler(ds, "rgb", 1, 0, jitter=False).batch()[0]
    tc = TrainConfig(model="fcn8s", input="rgb", width=cfg.vgg_width, device=str(device))
    now = build_model(tc, len(ds.classes)).to(device).eval()  # eval for the comparison: no dropout
    before = _before(now)
    with torch.no_grad():
        x = frame[0].x[None].to(device)
        logits_diff = (now(x) - before(x)).abs().max().item()
    now.train(), before.train()
    steps = {"now": _train_step(now, sgd(now.parameters(), 1e-4, 0.9, 5e-4), frame, K, device, False),
             "before": _train_step(before, torch.optim.SGD(before.parameters(), lr=1e-4, momentum=0.9,
                                                           weight_decay=5e-4), frame, K, device, False)}
    times = interleaved(steps, cfg.steps)
    ratio = round_ratios(times["before"], times["now"])
    result = {"config": asdict(cfg), "device": str(device), "torch_threads": torch.get_num_threads(),
              "now_step_s": statistics.median(times["now"]), "before_step_s": statistics.median(times["before"]),
              "speedup": ratio["median"], "speedup_range": ratio["range"],
              "logits_max_abs_diff": logits_diff}
    if out is not None:
        (out / "fcn8s_speed.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def report(result: dict) -> str:
    c = result["config"]
    return (f"FCN-8s training step, {c['width']}x{c['height']}, VGG width {c['vgg_width']}, {result['device']} "
            f"({result['torch_threads']} threads): fc6 as a matrix product + fused SGD {result['now_step_s']:.3f} s, "
            f"nn.Conv2d + foreach SGD {result['before_step_s']:.3f} s: {result['speedup']:.1f}x faster (rounds "
            f"{result['speedup_range'][0]:.1f}-{result['speedup_range'][1]:.1f}x); logits differ by at most "
            f"{result['logits_max_abs_diff']:.1e}")
