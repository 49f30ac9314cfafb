"""How fast `scenegen render` is, against a bare render loop, in one run.

Both sides render the same scenes with the same worker pool and the same
passes (colour, and the label pass that yields depth, class and instance).
The bare loop skips PNG encoding and every file, so the ratio is what writing
a dataset costs on top of rendering it. Each worker also reports its resident
memory after every scene, to show it stays flat over thousands of frames.
"""
from __future__ import annotations

import json
import platform as platform_mod
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from scenegen import gl
from scenegen.assets.library import select_assets
from scenegen.classes import classes
from scenegen.config import GeneratorConfig, RenderConfig
from scenegen.generate import default_workers, render_dataset, run_pool


@dataclass
class SpeedConfig:
    scenes: int = 10
    frames: int = 100
    width: int = 640
    height: int = 480
    workers: int = 0  # 0 = one per core
    gl: str = "auto"
    seed: int = 0
    protocol_frames: int = 100 * 100  # the size the "full protocol" estimate is made for


def run(cfg: SpeedConfig, out: Path | None = None, progress: bool = True) -> dict:
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)  # fail before the minutes of rendering, not after
    platform = gl.resolve(cfg.gl)
    workers = cfg.workers or default_workers()
    gen = GeneratorConfig(scenes=cfg.scenes, frames=cfg.frames, seed=cfg.seed,
                          render=RenderConfig(width=cfg.width, height=cfg.height))
    with tempfile.TemporaryDirectory(prefix="scenegen-bench-") as tmp:
        t0 = time.perf_counter()
        selection = select_assets(list(classes()), gen.assets)
        bare = run_pool(gen, selection, Path(tmp) / "bare", platform, list(range(cfg.scenes)), workers, progress,
                        write=False)
        bare_s = time.perf_counter() - t0
        summary = render_dataset(gen, Path(tmp) / "dataset", platform, workers, progress)
    bare_fps = sum(r["frames"] for r in bare) / bare_s
    per_worker: dict[int, list[float]] = {}
    for r in bare:  # results arrive in completion order, so per worker they are in time order
        per_worker.setdefault(r["pid"], []).append(r["rss"] / 2**20)
    result = {
        "config": asdict(cfg),
        "platform": platform,
        "workers": workers,
        "machine": {"cpu_count": default_workers(), "python": platform_mod.python_version(),
                    "processor": platform_mod.processor() or platform_mod.machine()},
        "bare_fps": bare_fps,
        "end_to_end_fps": summary.fps,
        "ratio": summary.fps / bare_fps,
        "end_to_end_seconds": summary.seconds,
        "bytes_per_frame": summary.bytes_on_disk / max(summary.frames_written, 1),
        "protocol_minutes_estimate": cfg.protocol_frames / summary.fps / 60,
        # resident memory of each worker after each of its scenes, in order (bare loop)
        "worker_rss_mib": list(per_worker.values()),
        "peak_worker_rss_mib": summary.peak_worker_rss / 2**20,
    }
    if out is not None:
        (out / "scenegen_speed.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def report(result: dict) -> str:
    c = result["config"]
    return "\n".join([
        f"scenegen speed, {c['scenes']} scenes x {c['frames']} frames at {c['width']}x{c['height']}, "
        f"{result['workers']} workers, {result['platform']}",
        f"  bare render loop     {result['bare_fps']:7.2f} frames/s",
        f"  scenegen render      {result['end_to_end_fps']:7.2f} frames/s   ratio {result['ratio']:.2f} (target >= 0.7)",
        f"  full protocol (100 x 100) at this rate: {result['protocol_minutes_estimate']:.1f} min (target <= 10)",
        f"  disk {result['bytes_per_frame'] / 1e3:.0f} kB/frame",
    ] + [
        f"  worker {k}: {len(rss)} scenes, memory after the first {rss[0]:.0f} MiB, half-way {rss[len(rss) // 2]:.0f} MiB, "
        f"last {rss[-1]:.0f} MiB" for k, rss in enumerate(result["worker_rss_mib"])
    ])
