"""FCN-8s's training step as the code runs it against the step before its speed changes, in one run.

In float32: before, fc6 (7x7, 512 -> 4096 channels over pool5's few positions) as ``nn.Conv2d`` and torch's
default (foreach) SGD; now, fc6 as ``darnn.models.layers.MatmulConv2d`` and ``darnn.train.sgd`` (fused).
Where the CPU computes bf16 natively (the precision ``train`` then picks), also the bf16 step with the fc
layers in float32 (``FCN8s.fc_float32``, now) against the same step with them under autocast. All models
hold the same weights; their steps alternate and each ratio is the median of the rounds' ratios.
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
from darnn.device import pick_device, pick_precision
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
    def fused_step(model, precision="fp32"):  # as darnn.train steps: its fused SGD
        return _train_step(model, sgd(model.parameters(), 1e-4, 0.9, 5e-4), frame, K, device, False, precision)

    steps = {"now": fused_step(now),
             "before": _train_step(before, torch.optim.SGD(before.parameters(), lr=1e-4, momentum=0.9,
                                                           weight_decay=5e-4), frame, K, device, False)}
    # fc_float32 only leaves the CPU's autocast, so the bf16 pair is timed on a CPU with native bf16 only
    bf16 = device.type == "cpu" and pick_precision("auto", device) == "bf16"
    if bf16:
        fc_bf16 = copy.deepcopy(now)
        fc_bf16.fc_float32 = False
        steps["now_bf16"], steps["fc_bf16"] = fused_step(now, "bf16"), fused_step(fc_bf16, "bf16")
    times = interleaved(steps, cfg.steps)
    ratio = round_ratios(times["before"], times["now"])
    result = {"config": asdict(cfg), "device": str(device), "torch_threads": torch.get_num_threads(),
              "now_step_s": statistics.median(times["now"]), "before_step_s": statistics.median(times["before"]),
              "speedup": ratio["median"], "speedup_range": ratio["range"],
              "logits_max_abs_diff": logits_diff}
    if bf16:
        r = round_ratios(times["fc_bf16"], times["now_bf16"])
        result["bf16"] = {"fc_float32_step_s": statistics.median(times["now_bf16"]),
                          "fc_bf16_step_s": statistics.median(times["fc_bf16"]),
                          "speedup": r["median"], "speedup_range": r["range"]}
    if out is not None:
        (out / "fcn8s_speed.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def report(result: dict) -> str:
    c = result["config"]
    return (f"FCN-8s training step, {c['width']}x{c['height']}, VGG width {c['vgg_width']}, {result['device']} "
            f"({result['torch_threads']} threads): fc6 as a matrix product + fused SGD {result['now_step_s']:.3f} s, "
            f"nn.Conv2d + foreach SGD {result['before_step_s']:.3f} s: {result['speedup']:.1f}x faster (rounds "
            f"{result['speedup_range'][0]:.1f}-{result['speedup_range'][1]:.1f}x); logits differ by at most "
            f"{result['logits_max_abs_diff']:.1e}" + _report_bf16(result.get("bf16")))


def _report_bf16(r: dict | None) -> str:
    if r is None:
        return ""
    return (f"\nbf16 step: fc layers in float32 {r['fc_float32_step_s']:.3f} s, under autocast "
            f"{r['fc_bf16_step_s']:.3f} s: {r['speedup']:.2f}x faster (rounds {r['speedup_range'][0]:.2f}-"
            f"{r['speedup_range'][1]:.2f}x)")
