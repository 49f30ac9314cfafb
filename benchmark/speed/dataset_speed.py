"""How fast a long video opens and reads in each layout (``darnn-bench bench dataset-speed``).

One tiny rendered scene's frames, repeated to ``frames`` frames, are a native video (hard links to the
rendered PNGs); ``scenegen convert`` writes it in every other layout. Per layout: seconds to open the
folder (``open_dataset``), to open the video (RGB-D Scenes v2: its depth-unit and pose checks, then cached),
and to read every frame (colour, depth and labels where the layout has them: RGB-D Scenes v2 projects its
cloud into each frame on the first pass and reads the label cache on the second).
"""
from __future__ import annotations

import os
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from scenegen import format as fmt
from scenegen.convert import convert
from scenegen.layouts import LAYOUT_NAMES, DataSpec, open_dataset

from ..render import render


@dataclass
class DatasetSpeedConfig:
    frames: int = 10000
    rendered: int = 20  # frames actually rendered (repeated to ``frames``)
    width: int = 64
    height: int = 48
    layouts: tuple[str, ...] = LAYOUT_NAMES


def long_native(src: Path, out: Path, frames: int) -> Path:
    """A native one-video dataset of ``frames`` frames: the first scene of ``src`` repeated (hard links)."""
    ds = open_dataset(src)
    scene = ds.scene(ds.scene_names()[0])
    name = "scene_0000"
    path = fmt.scene_dir(out, name)
    for p in ds.passes:
        (path / p).mkdir(parents=True, exist_ok=True)
    for i in range(frames):
        for p in ds.passes:
            os.link(fmt.frame_file(scene.path, p, i % len(scene)), fmt.frame_file(path, p, i))
    fmt.write_json_atomic(path / fmt.SCENE_FILE, {"name": name, "split": "test", "objects": [], "frames": [
        fmt.frame_record(i, scene.poses[i % len(scene)], i / 30.0) for i in range(frames)]})
    fmt.write_json_atomic(out / fmt.DATASET_FILE, fmt.converted_header(ds.classes, ds.K, ds.width, ds.height,
                                                                       {"test": [name]}, ds.passes,
                                                                       {"layout": "native", "rendered": True}))
    return out


def _time(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def _read_all(scene) -> None:
    for i in range(len(scene)):
        scene.frame(i)


def run(cfg: DatasetSpeedConfig, out: Path | None = None, progress: bool = True) -> dict:
    cache = os.environ.get("SCENEGEN_CACHE")
    rows = []
    with tempfile.TemporaryDirectory(prefix="dataset-speed-") as tmp:
        tmp = Path(tmp)
        os.environ["SCENEGEN_CACHE"] = str(tmp / "cache")  # a cold label cache, removed afterwards
        try:
            render(tmp / "rendered", 1, cfg.rendered, (cfg.width, cfg.height), progress=progress)
            native = long_native(tmp / "rendered", tmp / "native", cfg.frames)
            for layout in cfg.layouts:
                root = native
                written = None
                if layout != "native":
                    summary, written = _time(lambda: convert(DataSpec(str(native)), tmp / layout, layout, progress))
                    root = tmp / layout
                ds, t_open = _time(lambda: open_dataset(root))
                scene, t_scene = _time(lambda: ds.scene(ds.scene_names()[0]))
                _, t_read = _time(lambda: _read_all(scene))
                row = {"layout": layout, "frames": len(scene), "open_seconds": t_open, "scene_seconds": t_scene,
                       "read_seconds": t_read, "frames_per_second": len(scene) / t_read, "write_seconds": written}
                if layout == "rgbd-scenes-v2":  # labels now come from the cache
                    ds2, row["reopen_seconds"] = _time(lambda: open_dataset(root))
                    scene2, row["scene_again_seconds"] = _time(lambda: ds2.scene(ds2.scene_names()[0]))
                    _, row["read_again_seconds"] = _time(lambda: _read_all(scene2))
                rows.append(row)
        finally:
            if cache is None:
                os.environ.pop("SCENEGEN_CACHE", None)
            else:
                os.environ["SCENEGEN_CACHE"] = cache
    from ..provenance import git_revision

    result = {"config": asdict(cfg), "git_revision": git_revision(), "rows": rows}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        fmt.write_json_atomic(out / "dataset_speed.json", result)
    return result


def report(result: dict) -> str:
    c = result["config"]
    lines = [f"a {c['frames']}-frame video at {c['width']}x{c['height']} in each layout (seconds; git "
             f"{str(result.get('git_revision'))[:12]}):"]
    for r in result["rows"]:
        line = (f"  {r['layout']:<21} open {r['open_seconds']:.2f}, video {r['scene_seconds']:.2f}, every frame "
                f"{r['read_seconds']:.1f} ({r['frames_per_second']:.0f} frames/s)")
        if "read_again_seconds" in r:
            line += (f"; again (label cache): open {r['reopen_seconds']:.2f}, video {r['scene_again_seconds']:.2f}, "
                     f"every frame {r['read_again_seconds']:.1f}")
        lines.append(line)
    return "\n".join(lines)
