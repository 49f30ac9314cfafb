"""How fast `scenegen render` is, against a bare render loop, in one run; with sensor noise on the depth
(``--depth-noise``: each model's end-to-end frames/s over the clean run's, the same scenes and pool); and the
room protocol (``--protocol rgbd-scenes``, clean depth, the same number of scenes, frames and size) over the
table-top's; these in interleaved rounds with a clean table-top run in each.

Both sides render the same scenes with the same worker pool and the same
passes (colour, and the label pass that yields depth, class and instance).
The bare loop skips PNG encoding and every file, so the ratio is what writing
a dataset costs on top of rendering it. Each worker also reports its resident
memory after every scene, to show it stays flat over thousands of frames.
"""
from __future__ import annotations

import json
import platform as platform_mod
import shutil
import statistics
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from scenegen import format as fmt
from scenegen import gl
from scenegen.assets.library import select_assets
from scenegen.classes import classes
from scenegen.config import GeneratorConfig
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
    noise_models: tuple[str, ...] = ("kinect-v1", "azure")  # rendered again with each, for their cost
    noise_rounds: int = 3  # interleaved rounds of clean, noisy and room runs: one run each is within the machine's noise
    rooms: bool = True  # the room protocol too, for its cost


ENCODE_FRAMES = 40  # frames of the written dataset the PNG encoders are compared on


def _encoders(levels: tuple[int, ...]) -> dict:
    """name -> function(image (H, W[, 3]) as stored, RGB) -> PNG bytes."""
    def opencv(level):
        def encode(a):
            bgr = cv2.cvtColor(a, cv2.COLOR_RGB2BGR) if a.ndim == 3 else a  # OpenCV stores BGR
            ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, level])
            assert ok
            return buf.tobytes()
        return encode
    out = {f"ours-{d}-{level}": (lambda a, level=level, d=d: fmt.encode_png(a, level, d))
           for d in fmt.DEFLATE for level in levels}  # ISA-L's deflate (what render writes) and zlib's
    out.update({f"opencv-{level}": opencv(level) for level in levels})
    return out


def compare_encoders(frames: list[dict], levels: tuple[int, ...] = (1, 3), rounds: int = 3) -> dict:
    """Our encoder (``format.encode_png``, with ISA-L's and with zlib's deflate) against OpenCV's ``imencode`` at each level, on the same frames
    (every pass of each): frames/s of encoding alone (the median of ``rounds`` interleaved rounds) and bytes
    per frame; each output is checked to decode (by OpenCV) to the frame exactly and to be the same bytes
    when encoded again."""
    encoders = _encoders(levels)
    seconds = {k: [] for k in encoders}
    sizes = {}
    for r in range(rounds):
        for name, enc in (list(encoders.items()) if r % 2 == 0 else list(encoders.items())[::-1]):
            t = time.perf_counter()
            blobs = [enc(a) for f in frames for a in f.values()]
            seconds[name].append(time.perf_counter() - t)
            sizes[name] = sum(len(b) for b in blobs) / len(frames)
            if r == 0:
                images = [a for f in frames for a in f.values()]
                for a, b in zip(images, blobs):
                    back = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED)
                    back = cv2.cvtColor(back, cv2.COLOR_BGR2RGB) if back.ndim == 3 else back
                    assert np.array_equal(back, a), f"{name} is not lossless"
                assert enc(images[0]) == blobs[0], f"{name} is not deterministic"
    return {name: {"fps": len(frames) / statistics.median(t), "bytes_per_frame": sizes[name],
                   "seconds_rounds": t} for name, t in seconds.items()}


def _config(cfg: SpeedConfig, protocol: str, noise: str) -> GeneratorConfig:
    """The generator of one side of the comparison: the same scenes, frames, seed and size on every side."""
    return GeneratorConfig.for_protocol(protocol, scenes=cfg.scenes, frames=cfg.frames, seed=cfg.seed,
                                        render_width=cfg.width, render_height=cfg.height, render_depth_noise=noise)


def _rounds(cfg: SpeedConfig, tmp: Path, platform: str, workers: int, progress: bool) -> dict:
    """The same scenes rendered clean, with each noise model and (``cfg.rooms``) the room protocol's scenes
    clean, ``cfg.noise_rounds`` interleaved rounds (the order reversed every other round, so drift in the
    machine's speed falls on every side alike). Returns {"fps": {side: [frames/s per round]}, "ratio":
    {side: median over rounds of its frames/s over the same round's clean table-top run}, "cpu_ms":
    {side: [the workers' CPU milliseconds a frame per round]}, "cpu_ratio": {side: median over rounds of the
    clean run's CPU a frame over its own}}; sides "none", the models, and "rooms". The CPU figures count what
    the workers did, not what the machine's other tenants took from them: wall time drifts more."""
    sides = {"none": ("shapenet-scene", "none"), **{m: ("shapenet-scene", m) for m in cfg.noise_models}}
    if cfg.rooms:  # rooms: more and bigger meshes in view, a clean depth pass to compare like with like
        sides["rooms"] = ("rgbd-scenes", "none")
    names = list(sides)
    fps: dict[str, list[float]] = {side: [] for side in names}
    cpu_ms: dict[str, list[float]] = {side: [] for side in names}
    for r in range(cfg.noise_rounds if len(names) > 1 else 0):
        for side in (names if r % 2 == 0 else names[::-1]):
            folder = tmp / f"round-{side}-{r}"
            summary = render_dataset(_config(cfg, *sides[side]), folder, platform, workers, progress)
            fps[side].append(summary.fps)
            cpu_ms[side].append(1e3 * summary.worker_cpu_seconds / max(summary.frames_written, 1))
            shutil.rmtree(folder)
    others = [m for m in names if m != "none"]
    return {"fps": fps, "ratio": {m: statistics.median(f / c for f, c in zip(fps[m], fps["none"])) for m in others},
            "cpu_ms": cpu_ms,
            "cpu_ratio": {m: statistics.median(c / f for f, c in zip(cpu_ms[m], cpu_ms["none"])) for m in others}}


def run(cfg: SpeedConfig, out: Path | None = None, progress: bool = True) -> dict:
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)  # fail before the minutes of rendering, not after
    platform = gl.resolve(cfg.gl)
    workers = cfg.workers or default_workers()
    gen = _config(cfg, "shapenet-scene", "none")
    with tempfile.TemporaryDirectory(prefix="scenegen-bench-") as tmp:
        t0 = time.perf_counter()
        selection = select_assets(list(classes()), gen.assets)
        bare = run_pool(gen, selection, Path(tmp) / "bare", platform, list(range(cfg.scenes)), workers, progress,
                        write=False)
        bare_s = time.perf_counter() - t0
        summary = render_dataset(gen, Path(tmp) / "dataset", platform, workers, progress)
        written = Path(tmp) / "dataset" / fmt.SCENES_DIR
        frames = [{p: fmt.read_png(fmt.frame_file(sc, p, i)) for p in fmt.PASSES}
                  for sc in sorted(written.iterdir()) for i in range(cfg.frames)][:ENCODE_FRAMES]
        encoders = compare_encoders(frames)
        rounds = _rounds(cfg, Path(tmp), platform, workers, progress)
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
        # end to end with each sensor noise model, and over the clean run's frames/s (target >= 0.9)
        "noise_fps": {m: statistics.median(rounds["fps"][m]) for m in cfg.noise_models},
        "noise_rounds_fps": {m: f for m, f in rounds["fps"].items() if m != "rooms"},
        "noise_ratio": {m: rounds["ratio"][m] for m in cfg.noise_models},
        # the workers' CPU milliseconds a frame per round, and the clean run's over each model's (median)
        "rounds_cpu_ms_per_frame": rounds["cpu_ms"],
        "noise_cpu_ratio": {m: rounds["cpu_ratio"][m] for m in cfg.noise_models},
        # end to end with the room protocol, and over the table-top's frames/s (target >= 0.5)
        "rooms_fps": statistics.median(rounds["fps"]["rooms"]) if cfg.rooms else None,
        "rooms_rounds_fps": rounds["fps"].get("rooms"), "rooms_ratio": rounds["ratio"].get("rooms"),
        "rooms_cpu_ratio": rounds["cpu_ratio"].get("rooms"),
        # resident memory of each worker after each of its scenes, in order (bare loop)
        "worker_rss_mib": list(per_worker.values()),
        "peak_worker_rss_mib": summary.peak_worker_rss / 2**20,
        # encoding alone, in the main process, on the same frames: what `scenegen render` writes with vs OpenCV
        "png_encoders": {"frames": len(frames), "in_use": f"ours-isal-{gen.render.png_compression}", **encoders},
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
        f"  with --depth-noise {m}: {f:7.2f} frames/s, {result['noise_ratio'][m]:.2f} of the clean run (target >= 0.9; "
        f"median of {len(result['noise_rounds_fps'][m])} interleaved rounds); workers' CPU a frame "
        f"{statistics.median(result['rounds_cpu_ms_per_frame'][m]):.0f} ms against "
        f"{statistics.median(result['rounds_cpu_ms_per_frame']['none']):.0f}: {result['noise_cpu_ratio'][m]:.2f}"
        for m, f in result.get("noise_fps", {}).items()
    ] + ([
        f"  --protocol rgbd-scenes (rooms): {result['rooms_fps']:7.2f} frames/s, {result['rooms_ratio']:.2f} of the "
        f"table-top's (target >= 0.5; median of {len(result['rooms_rounds_fps'])} interleaved rounds); by the "
        f"workers' CPU a frame {result['rooms_cpu_ratio']:.2f}"]
        if result.get("rooms_fps") else []) + [
        f"  PNG encoding alone, same {result['png_encoders']['frames']} frames x 4 passes: " + "; ".join(
            f"{k} {v['fps']:.0f} frames/s {v['bytes_per_frame'] / 1e3:.0f} kB/frame"
            for k, v in result["png_encoders"].items() if isinstance(v, dict))
        + f" (scenegen render uses {result['png_encoders']['in_use']})",
    ] + [
        f"  worker {k}: {len(rss)} scenes, memory after the first {rss[0]:.0f} MiB, half-way {rss[len(rss) // 2]:.0f} MiB, "
        f"last {rss[-1]:.0f} MiB" for k, rss in enumerate(result["worker_rss_mib"])
    ])
