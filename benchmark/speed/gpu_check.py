"""``darnn-bench bench gpu-check``: the CUDA path in one prepared run (minutes), written to ``gpu_check.json``.

On one device, at one image size (640x480 by default): FCN and DA-RNN training-step time on the same 3
frames (steps interleaved, as in ``darnn_speed``) and evaluation frames/s, in fp32 and bf16; KinectFusion
frames/s with 256^3 and 512^3 volumes (the same 1.28 m box, finer voxels); the whole system (DA-RNN
RGB-D labels, ICP tracking, TSDF and label fusion) in frames/s; peak device memory of each; and the
fraction of a DA-RNN training step's wall time the device spends in kernels (torch.profiler). It runs on a
CPU too (tiny sizes, for the tests): memory is then the process's peak RSS and "busy" the time in CPU ops.
"""
from __future__ import annotations

import json
import resource
import statistics
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from scenegen.dataset import Dataset

from scenegen.allocator import retain_freed_memory
from darnn.data import TrainSampler
from darnn.device import pick_device, pick_precision
from darnn.inference import frame_logits, recurrent_step
from darnn.kinfu import KinFuConfig, VolumeConfig
from darnn.system import fuse_scene
from darnn.train import TrainConfig, build_model, sgd, train

from .darnn_speed import _train_step
from .timing import interleaved, round_ratios
from ..render import render

BOX_METRES = 1.28  # the volumes' side: 256 voxels of 5 mm (PROTOCOL.md), 512 of 2.5 mm
TARGETS = {"system_fps": 30.0, "darnn_over_fcn_step": 1.2}  # on one H100-class GPU (issue 12)


@dataclass
class GpuCheckConfig:
    width: int = 640
    height: int = 480
    frames: int = 12  # per video (2 videos rendered: one trains the system's tiny DA-RNN, one is fused)
    volumes: tuple[int, ...] = (256, 512)
    steps: int = 5  # timed training rounds per precision
    precisions: tuple[str, ...] = ("fp32", "bf16")
    vgg_width: float = 1.0
    device: str = "auto"


class _Memory:
    """Peak memory of one measurement: the device's allocator on CUDA, the process's RSS (never reset) on CPU."""

    def __init__(self, device: torch.device):
        self.device = device

    def __enter__(self):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
        return self

    def __exit__(self, *exc):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            self.peak = torch.cuda.max_memory_allocated(self.device)
        else:
            self.peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


@torch.no_grad()
def _eval_fps(model, clip, K, device, recurrent: bool, precision: str, frames: int) -> float:
    def video():
        h = w = prev = None
        for s in (clip * (frames // len(clip) + 1))[:frames]:
            if recurrent:
                _, h, w, _ = recurrent_step(model, s, prev, h, w, K, device, precision)
                prev = s
            else:
                frame_logits(model, s, device, precision)
        _sync(device)
    video()  # warm-up
    t = time.perf_counter()
    video()
    return frames / (time.perf_counter() - t)


def _busy_fraction(fn, device: torch.device, steps: int = 2) -> float:
    """Kernel time (CUDA) or op time (CPU) over wall time for ``steps`` calls of ``fn``, by torch.profiler."""
    from torch.profiler import ProfilerActivity, profile

    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == "cuda" else [])
    fn()
    with profile(activities=activities) as prof:
        t = time.perf_counter()
        for _ in range(steps):
            fn()
        wall_us = (time.perf_counter() - t) * 1e6
    events = prof.key_averages()
    if device.type == "cuda":
        busy = sum(getattr(e, "self_device_time_total", getattr(e, "self_cuda_time_total", 0)) for e in events)
    else:
        busy = sum(e.self_cpu_time_total for e in events)
    return float(busy / wall_us) if wall_us > 0 else 0.0


def _networks(cfg: GpuCheckConfig, ds: Dataset, device: torch.device) -> list[dict]:
    K = torch.as_tensor(ds.K, dtype=torch.float32)
    clip = TrainSampler(ds, "rgb", 3, 0, jitter=False).batch()[0]
    rows = []
    for precision in cfg.precisions:
        torch.manual_seed(0)
        models, opts, steps, memory = {}, {}, {}, {}
        for kind in ("fcn", "darnn"):
            models[kind] = build_model(TrainConfig(model=kind, input="rgb", width=cfg.vgg_width), len(ds.classes)).to(device)
            opts[kind] = sgd(models[kind].parameters(), 1e-6, 0.9, 0.0)
            steps[kind] = _train_step(models[kind], opts[kind], clip, K, device, kind == "darnn", precision)
            with _Memory(device) as m:
                steps[kind]()
            memory[kind] = m.peak
        times = interleaved(steps, cfg.steps)
        ratio = round_ratios(times["darnn"], times["fcn"])
        row = {"precision": precision, "fcn_step_s": statistics.median(times["fcn"]),
               "darnn_step_s": statistics.median(times["darnn"]), "darnn_over_fcn_step": ratio["median"],
               "darnn_over_fcn_step_range": ratio["range"],
               "fcn_step_peak_memory_bytes": memory["fcn"], "darnn_step_peak_memory_bytes": memory["darnn"],
               "darnn_step_busy_fraction": _busy_fraction(steps["darnn"], device)}
        for kind, model in models.items():
            model.eval()
            with _Memory(device) as m:
                row[f"{kind}_eval_fps"] = _eval_fps(model, clip, K, device, kind == "darnn", precision, 3 * cfg.steps)
            row[f"{kind}_eval_peak_memory_bytes"] = m.peak
        rows.append(row)
        del models, opts, steps
        if device.type == "cuda":
            torch.cuda.empty_cache()
    return rows


def _fuse(cfg: GpuCheckConfig, data: Path, scene: str, out: Path, n: int, labels: str, device: torch.device,
          poses: str = "icp") -> dict:
    kc = KinFuConfig(volume=VolumeConfig(BOX_METRES / n, (n, n, n), kind="dense"), poses=poses)
    with _Memory(device) as m:
        stats = fuse_scene(data, scene, out, kc, labels, "frames", cfg.device, progress=False)
    return {"volume": n, "voxel_size": BOX_METRES / n, "fps": stats["fps"], "stage_fps": stats["stage_fps"],
            "ate_rmse": stats["ate"]["rmse"], "lost_frames": stats["lost_frames"], "peak_memory_bytes": m.peak}


def run(cfg: GpuCheckConfig, out: Path | None = None, progress: bool = True) -> dict:
    device = pick_device(cfg.device)
    if device.type == "cpu":
        retain_freed_memory()
    precisions = [p for p in cfg.precisions if p == "fp32" or pick_precision("auto", device) == "bf16"]
    skipped = sorted(set(cfg.precisions) - set(precisions))  # bf16 where the device only emulates it
    cfg_used = GpuCheckConfig(**{**asdict(cfg), "precisions": tuple(precisions)})
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="darnn-gpu-check-") as tmp:
        data = Path(tmp) / "data"
        ds = render(data, 2, max(cfg.frames, 3), (cfg.width, cfg.height))
        networks = _networks(cfg_used, ds, device)
        test = ds.scene_names("test")[0]
        kinfu = [_fuse(cfg, data, test, Path(tmp) / f"kinfu-{n}", n, "none", device) for n in cfg.volumes]
        # The whole system needs a DA-RNN RGB-D checkpoint; its weights do not change its speed: 2 iterations.
        system_net = Path(tmp) / "darnn-rgbd"
        train(TrainConfig(model="darnn", input="rgbd", width=cfg.vgg_width, iterations=2, lr=1e-6, lr_step=10,
                          checkpoint_every=2, device=cfg.device, jitter=False), data, system_net, progress=False)
        system = _fuse(cfg, data, test, Path(tmp) / "system", cfg.volumes[0], str(system_net / "checkpoint.pt"), device)
    result = {
        "config": asdict(cfg_used), "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "torch": torch.__version__, "torch_threads": torch.get_num_threads(), "precisions_skipped": skipped,
        "memory": "peak CUDA allocator bytes" if device.type == "cuda" else "peak process RSS bytes (never reset)",
        "busy": "CUDA kernel time / wall time" if device.type == "cuda" else "CPU op self time / wall time",
        "networks": networks, "kinfu": kinfu, "system": system, "seconds": time.perf_counter() - t0,
    }
    result["targets"] = _judge(result, device)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        tmp = out / ".gpu_check.json.tmp"
        tmp.write_text(json.dumps(result, indent=1) + "\n")
        tmp.replace(out / "gpu_check.json")
    return result


def _judge(result: dict, device: torch.device) -> dict:
    """The issue's targets, judged only on a CUDA device at 640x480 (they are GPU targets)."""
    c = result["config"]
    judged = device.type == "cuda" and (c["width"], c["height"]) == (640, 480)
    best_ratio = min(r["darnn_over_fcn_step"] for r in result["networks"])
    out = {"judged": judged, "system_fps": result["system"]["fps"], "system_fps_target": TARGETS["system_fps"],
           "darnn_over_fcn_step": best_ratio, "darnn_over_fcn_step_target": TARGETS["darnn_over_fcn_step"]}
    if judged:
        out["system_fps_met"] = out["system_fps"] >= TARGETS["system_fps"]
        out["darnn_over_fcn_step_met"] = best_ratio <= TARGETS["darnn_over_fcn_step"]
    return out


def report(result: dict) -> str:
    c = result["config"]
    mib = 2 ** 20
    lines = [f"gpu-check on {result['device']} ({result['device_name']}), {c['width']}x{c['height']}, VGG width "
             f"{c['vgg_width']}, {result['seconds']:.0f} s" + (f"; skipped {', '.join(result['precisions_skipped'])}"
                                                             " (not native here)" if result["precisions_skipped"] else "")]
    for r in result["networks"]:
        lines.append(f"  {r['precision']}: train step on 3 frames FCN {r['fcn_step_s']:.3f} s, DA-RNN "
                     f"{r['darnn_step_s']:.3f} s (x{r['darnn_over_fcn_step']:.2f}); evaluation FCN "
                     f"{r['fcn_eval_fps']:.1f}, DA-RNN {r['darnn_eval_fps']:.1f} frames/s; peak memory "
                     f"{r['darnn_step_peak_memory_bytes'] / mib:.0f} MiB; DA-RNN step busy "
                     f"{100 * r['darnn_step_busy_fraction']:.0f}%")
    for k in result["kinfu"]:
        lines.append(f"  KinectFusion {k['volume']}^3: {k['fps']:.1f} frames/s, peak memory "
                     f"{k['peak_memory_bytes'] / mib:.0f} MiB, ATE {1000 * k['ate_rmse']:.2f} mm")
    s, t = result["system"], result["targets"]
    lines.append(f"  system (DA-RNN RGB-D + ICP + fusion, {s['volume']}^3): {s['fps']:.1f} frames/s, peak memory "
                 f"{s['peak_memory_bytes'] / mib:.0f} MiB")
    if t["judged"]:
        lines.append(f"  targets: system >= {t['system_fps_target']:.0f} frames/s "
                     f"{'met' if t['system_fps_met'] else 'NOT met'}; DA-RNN step <= "
                     f"{t['darnn_over_fcn_step_target']}x FCN {'met' if t['darnn_over_fcn_step_met'] else 'NOT met'}")
    else:
        lines.append("  targets not judged: they are for one CUDA GPU at 640x480")
    return "\n".join(lines)
