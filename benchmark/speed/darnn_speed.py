"""DA-RNN against FCN: training-step time on the same 3 frames, and evaluation frames/s, in one run.

The FCN takes the 3 frames as 3 single-frame iterations; the DA-RNN takes them as one clip (association
and DA-RU on top of the same VGG16 layout). Training steps of the two alternate and the medians are
compared, so that the shared machine's slow spells fall on both. Frames come from a scenegen dataset rendered at each size.
"""
from __future__ import annotations

import json
import statistics
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from scenegen.allocator import retain_freed_memory
from darnn.data import TrainSampler
from darnn.device import pick_device
from darnn.inference import recurrent_step
from darnn.train import TrainConfig, build_model, clip_loss, sgd

from ..render import render
from .timing import interleaved, round_ratios


@dataclass
class DarnnSpeedConfig:
    sizes: tuple[tuple[int, int], ...] = ((160, 128), (320, 240))
    width: float = 1.0
    input: str = "rgb"
    steps: int = 9  # timed rounds of each model (after one warm-up)
    eval_frames: int = 20
    device: str = "auto"


def _time(fn, steps: int) -> float:
    fn()  # warm-up
    t = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - t) / steps


def _train_step(model, opt, clip, K, device, recurrent: bool, precision: str = "fp32"):
    """One training step on the 3 frames: a DA-RNN clip, or 3 single-frame FCN iterations' worth; it waits
    for the device, so that timing it times the step (gpu_check uses it on CUDA)."""
    def step():
        opt.zero_grad()
        if recurrent:
            clip_loss(model, clip, K, device, True, precision).backward()
        else:
            for s in clip:  # the same 3 frames, one per iteration
                clip_loss(model, [s], K, device, False, precision).backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
    return step


def run(cfg: DarnnSpeedConfig, out: Path | None = None, progress: bool = True) -> dict:
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    device = pick_device(cfg.device)
    if device.type == "cpu":
        retain_freed_memory()  # as darnn.train does, for both models
    torch.manual_seed(0)
    rows = []
    with tempfile.TemporaryDirectory(prefix="darnn-bench-") as tmp:
        for w, h in cfg.sizes:
            data = Path(tmp) / f"{w}x{h}"
            ds = render(data, 2, max(cfg.eval_frames, 3), (w, h))
            K = torch.as_tensor(ds.K, dtype=torch.float32)
            clip = TrainSampler(ds, cfg.input, 3, 0, jitter=False).batch()[0]
            row = {"size": f"{w}x{h}"}
            models, steps = {}, {}
            for kind in ("fcn", "darnn"):
                tc = TrainConfig(model=kind, input=cfg.input, width=cfg.width, device=str(device))
                models[kind] = build_model(tc, len(ds.classes)).to(device)
                opt = sgd(models[kind].parameters(), 1e-4, 0.9, 0.0)  # as darnn.train steps
                steps[kind] = _train_step(models[kind], opt, clip, K, device, kind == "darnn")
            times = interleaved(steps, cfg.steps)
            for kind, t in times.items():
                row[f"{kind}_train_step_s"] = statistics.median(t)
            ratio = round_ratios(times["darnn"], times["fcn"])
            row["train_step_ratio"], row["train_step_ratio_range"] = ratio["median"], ratio["range"]
            for kind, model in models.items():
                model.eval()
                recurrent = kind == "darnn"

                @torch.no_grad()
                def evaluate_video():
                    hs = ws = prev = None
                    for s in clip * (cfg.eval_frames // 3):
                        if recurrent:
                            _, hs, ws, _ = recurrent_step(model, s, prev, hs, ws, K, device)
                            prev = s
                        else:
                            model(s.x[None].to(device))

                row[f"{kind}_eval_fps"] = (cfg.eval_frames // 3 * 3) / _time(evaluate_video, 1)
            rows.append(row)
    result = {"config": asdict(cfg), "device": str(device), "torch_threads": torch.get_num_threads(), "rows": rows}
    if out is not None:
        (out / "darnn_speed.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def report(result: dict) -> str:
    c = result["config"]
    lines = [f"DA-RNN vs FCN, VGG width {c['width']}, {c['input']} input, {result['device']} "
             f"({result['torch_threads']} threads)"]
    for r in result["rows"]:
        lines.append(f"  {r['size']:>8}: train step on 3 frames FCN {r['fcn_train_step_s']:.3f} s, DA-RNN "
                     f"{r['darnn_train_step_s']:.3f} s, ratio {r['train_step_ratio']:.2f} (target <= 1.2; rounds "
                     f"{r['train_step_ratio_range'][0]:.2f}-{r['train_step_ratio_range'][1]:.2f}); "
                     f"evaluation FCN {r['fcn_eval_fps']:.1f} frames/s, DA-RNN {r['darnn_eval_fps']:.1f} frames/s")
    return "\n".join(lines)

