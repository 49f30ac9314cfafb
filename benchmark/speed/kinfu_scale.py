"""Memory and speed of the two map volumes as the scene grows (``darnn-bench bench kinfu-scale``).

Videos: a rendered table-top (one ShapeNet Scene test video) and a 4 x 4 x 3 m room (``benchmark.room``),
640x480. Each configuration runs as ``darnn-bench fuse --labels gt --poses icp`` in a process of its own,
so its peak resident memory is its own: the table-top in the dense 256^3 box at 5 mm and sparse at 5 mm
and 2 mm; the room sparse at 5 mm (a dense box at 5 mm would need 800 x 800 x 600 voxels, 17 GiB with 10
classes) and dense at the room's size (2 cm). Reported: map bytes, peak memory, steady and whole-command
frames/s, ATE, and the sparse / dense ratios on the same video.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

from scenegen import format as fmt

from ..render import render
from .room import write_room


@dataclass
class ScaleConfig:
    frames: int = 60
    width: int = 640
    height: int = 480


#: (name, video, fuse options)
RUNS = [
    ("table-top, dense 256^3 at 5 mm", "tabletop", ["--volume", "dense", "--voxel-size", "0.005"]),
    ("table-top, sparse at 5 mm", "tabletop", ["--volume", "sparse", "--voxel-size", "0.005"]),
    ("table-top, sparse at 2 mm", "tabletop", ["--volume", "sparse", "--voxel-size", "0.002", "--truncation", "0.02"]),
    ("room, sparse at 5 mm", "room", ["--volume", "sparse", "--voxel-size", "0.005"]),
    ("room, dense 224x224x160 at 2 cm", "room", ["--volume", "dense", "--voxel-size", "0.02", "--dims", "224,224,160",
                                                "--truncation", "0.06"]),
]


def _fuse(data: Path, scene: str, out: Path, options: list[str]) -> dict:
    """fuse's stats.json, or {"error": its last line} when it failed (the other rows still run)."""
    cmd = [sys.executable, "-c", "from benchmark.cli import main; main()", "fuse", "--data", str(data), "--scene", scene,
           "--labels", "gt", "--poses", "icp", "--out", str(out), "--no-progress", *options]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        lines = proc.stderr.strip().splitlines()
        return {"error": lines[-1] if lines else f"exit code {proc.returncode}"}
    return json.loads((out / "stats.json").read_text())


def run(cfg: ScaleConfig, out: Path | None = None, progress: bool = True) -> dict:
    rows = []
    with tempfile.TemporaryDirectory(prefix="kinfu-scale-") as tmp:
        tmp = Path(tmp)
        table = render(tmp / "tabletop", 2, cfg.frames, (cfg.width, cfg.height), progress=progress)
        videos = {"tabletop": (tmp / "tabletop", table.scene_names("test")[0]),
                  "room": (write_room(tmp / "room", cfg.frames, cfg.width, cfg.height), "room")}
        for i, (name, video, options) in enumerate(RUNS):
            data, scene = videos[video]
            st = _fuse(data, scene, tmp / f"run{i}", options)
            if "error" in st:
                rows.append({"name": name, "video": video, "options": options, "error": st["error"]})
                continue
            rows.append({"name": name, "video": video, "options": options, "map_bytes": st["map_bytes"],
                         "peak_rss_bytes": st["peak_rss_bytes"], "fps": st["fps"], "seconds": st["seconds"],
                         "frames": st["frames"], "ate_rmse": st["ate"]["rmse"],
                         "map_iou": st.get("map_labels_2d", {}).get("mean_iou")})
    by = {r["name"]: r for r in rows}
    dense, sparse = by[RUNS[0][0]], by[RUNS[1][0]]
    both = "error" not in dense and "error" not in sparse
    result = {"config": asdict(cfg), "rows": rows,
              "tabletop_sparse_over_dense_bytes": sparse["map_bytes"] / dense["map_bytes"] if both else None,
              "tabletop_ate_difference_m": sparse["ate_rmse"] - dense["ate_rmse"] if both else None}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        fmt.write_json_atomic(out / "kinfu_scale.json", result)
    return result


def report(result: dict) -> str:
    c = result["config"]
    lines = [f"maps at {c['width']}x{c['height']}, {c['frames']} frames, --labels gt --poses icp, each its own process:"]
    for r in result["rows"]:
        if "error" in r:
            lines.append(f"  {r['name']:<34} failed: {r['error']}")
            continue
        lines.append(f"  {r['name']:<34} map {r['map_bytes'] / 2 ** 20:8.1f} MiB, peak {r['peak_rss_bytes'] / 2 ** 30:5.2f} "
                     f"GiB, {r['fps']:5.2f} frames/s steady, {r['frames'] / r['seconds']:5.2f} whole, ATE "
                     f"{1000 * r['ate_rmse']:.2f} mm, map IoU {r['map_iou'] if r['map_iou'] is None else round(100 * r['map_iou'], 1)}")
    if result["tabletop_sparse_over_dense_bytes"] is not None:
        lines.append(f"  table-top: sparse / dense map bytes {result['tabletop_sparse_over_dense_bytes']:.3f}, ATE "
                     f"sparse - dense {1000 * result['tabletop_ate_difference_m']:+.3f} mm")
    return "\n".join(lines)
