"""This KinectFusion against Open3D's tensor SLAM pipeline (``open3d.t.pipelines.slam``) on the same videos.

Two rows per video and volume (the dense grid and the block-sparse one). "preloaded": both get the same 640x480 depth frames from memory (file reading timed
for neither). "command": what users run, files read inside the timed loop on both sides: ours is
``darnn-bench fuse --poses icp --labels gt`` (``darnn.system.fuse_scene``: PNG reading, tracking, TSDF and
label fusion; its steady frames/s after 2 warm-up frames), Open3D's loop reads each depth and colour PNG
with ``open3d.t.io.read_image``. Both use the same voxel size, truncation (8 voxels: 0.04 m at 5 mm) and
depth range, and start from the dataset's first pose; frames/s and ATE RMSE (Horn-aligned, TUM) are
measured in one process, one system after the other (Open3D once per video; each of our volumes beside that
same run). Ours first runs 5 frames untimed with each volume, which compiles its fused kernels
(``darnn.compiled``; reported as ``warmup_seconds``).
Open3D is an optional extra (``pip install -e '.[open3d]'``; it needs Debian's libusb-1.0-0).
"""
from __future__ import annotations

import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from scenegen import format as fmt
from scenegen.layouts import open_dataset
from scenegen.errors import UserError

from scenegen.allocator import retain_freed_memory
from darnn.kinfu import KinectFusion, KinFuConfig, VolumeConfig
from darnn.kinfu.trajectory import ate

from ..render import render


@dataclass
class KinfuBenchConfig:
    scenes: int = 2
    frames: int = 100
    voxel_size: float = 0.005
    dims: tuple[int, int, int] = (256, 256, 256)
    near: float = 0.25
    far: float = 6.0
    volumes: tuple[str, ...] = ("dense", "sparse")


def _volume(cfg: KinfuBenchConfig, kind: str) -> VolumeConfig:
    return VolumeConfig(voxel_size=cfg.voxel_size, dims=cfg.dims, kind=kind)


def _ours(depths, poses, K, cfg: KinfuBenchConfig, centre, kind: str) -> dict:
    kcfg = KinFuConfig(volume=_volume(cfg, kind), box_centre=centre, near=cfg.near, far=cfg.far)
    kf = KinectFusion(kcfg, K, *depths[0].shape)
    t = time.perf_counter()
    for d, p in zip(depths, poses):
        kf.process(torch.from_numpy(d), torch.from_numpy(p))
    seconds = time.perf_counter() - t
    est = torch.stack(kf.poses).double().numpy()
    return {"fps": len(depths) / seconds, "ate": ate(est, poses), "lost": len(kf.lost), "map_bytes": kf.volume.nbytes}


def _ours_command(data: Path, name: str, cfg: KinfuBenchConfig, centre, out: Path, kind: str) -> dict:
    """``darnn-bench fuse --poses icp --labels gt --volume KIND`` on the whole video, as the CLI runs it."""
    from darnn.system import fuse_scene

    kcfg = KinFuConfig(volume=_volume(cfg, kind), box_centre=centre, near=cfg.near, far=cfg.far, poses="icp")
    stats = fuse_scene(data, name, out, kcfg, "gt", "frames", "cpu", progress=False)
    return {"fps": stats["fps"], "frames": stats["frames"], "warmup_frames": stats["warmup_frames"],
            "ate": stats["ate"], "lost": len(stats["lost_frames"]), "stage_fps": stats["stage_fps"]}


def _open3d(raw_depths, colors, poses, K, cfg: KinfuBenchConfig) -> dict:
    try:
        import open3d as o3d
        import open3d.core as o3c
    except ImportError as e:
        raise UserError(f"Open3D is not importable ({e}); pip install -e '.[open3d]' and apt-get install libusb-1.0-0")
    dev = o3c.Device("CPU:0")
    intr = o3c.Tensor(K, o3c.Dtype.Float64)
    from_files = isinstance(raw_depths[0], (str, Path))  # PNG paths: read inside the timed loop
    h, w = fmt.read_png(raw_depths[0]).shape if from_files else raw_depths[0].shape
    trunc_mult = 0.04 / cfg.voxel_size
    T = o3c.Tensor(poses[0], o3c.Dtype.Float64)
    model = o3d.t.pipelines.slam.Model(cfg.voxel_size, 16, 60000, T, dev)
    frame = o3d.t.pipelines.slam.Frame(h, w, intr, dev)
    ray = o3d.t.pipelines.slam.Frame(h, w, intr, dev)
    est, lost = [], 0

    def image(x):
        return o3d.t.io.read_image(str(x)) if from_files else o3d.t.geometry.Image(o3c.Tensor(x))

    t = time.perf_counter()
    for i, (d, c) in enumerate(zip(raw_depths, colors)):
        frame.set_data_from_image("depth", image(d))
        frame.set_data_from_image("color", image(c))  # its integrate wants colour
        if i > 0:
            try:
                res = model.track_frame_to_model(frame, ray, fmt.DEPTH_SCALE, cfg.far)
            except RuntimeError:  # "Singular 6x6 linear system": too few correspondences, a lost frame
                res = None
            if res is not None and np.isfinite(res.fitness) and res.fitness > 0.1:
                T = T @ res.transformation
            else:
                lost += 1
        model.update_frame_pose(i, T)
        model.integrate(frame, fmt.DEPTH_SCALE, cfg.far, trunc_mult)
        model.synthesize_model_frame(ray, fmt.DEPTH_SCALE, cfg.near, cfg.far, trunc_mult, False)
        est.append(T.cpu().numpy())
    seconds = time.perf_counter() - t
    return {"fps": len(raw_depths) / seconds, "ate": ate(np.asarray(est), poses), "lost": lost}


def run(cfg: KinfuBenchConfig, data: Path | None = None, out: Path | None = None, progress: bool = True) -> dict:
    retain_freed_memory(map_large=True)  # as darnn-bench fuse does; Open3D, in the same process, gets it as well
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="kinfu-bench-") as tmp:
        if data is None:  # the protocol's test half: scenes whose objects never appear in training
            data = Path(tmp) / "data"
            render(data, 2 * cfg.scenes, cfg.frames, progress=progress)
        ds = open_dataset(data)
        names = ds.scene_names("test")[:cfg.scenes]
        rows = []
        warmup: dict[str, float] = {}
        for name in tqdm(names, desc="kinfu vs open3d", disable=not progress):
            sc = ds.scene(name)
            n = min(cfg.frames, len(sc))
            raw = [fmt.read_png(fmt.frame_file(sc.path, "depth", i)) for i in range(n)]
            depths = [fmt.decode_depth(r) for r in raw]
            colors = [np.ascontiguousarray(fmt.read_png(fmt.frame_file(sc.path, "color", i))) for i in range(n)]
            poses = sc.poses[:n]
            lo, hi = ds.scene_extent(name)
            centre = tuple(float(v) for v in (lo + hi) / 2)
            o3d_row = _open3d(raw, colors, poses, ds.K, cfg)
            # the command rows: the whole video, both sides reading the PNGs in their loops
            files = [fmt.frame_file(sc.path, p, i) for p in ("depth", "color") for i in range(len(sc))]
            o3d_cmd = _open3d(files[:len(sc)], files[len(sc):], sc.poses, ds.K, cfg)
            for kind in cfg.volumes:
                if kind not in warmup:  # compiles the fused kernels (darnn.compiled) outside the timed runs
                    t = time.perf_counter()
                    _ours(depths[:5], poses[:5], ds.K, cfg, centre, kind)
                    warmup[kind] = time.perf_counter() - t
                ours = _ours(depths, poses, ds.K, cfg, centre, kind)
                cmd = _ours_command(data, name, cfg, centre, Path(tmp) / "fuse" / kind / name, kind)
                rows.append({"scene": name, "volume": kind, "frames": n, "ours": ours, "open3d": o3d_row,
                             "fps_ratio": ours["fps"] / o3d_row["fps"],
                             "command": {"ours": cmd, "open3d": o3d_cmd, "fps_ratio": cmd["fps"] / o3d_cmd["fps"]}})
    result = {"config": asdict(cfg), "size": [ds.width, ds.height], "torch_threads": torch.get_num_threads(),
              "warmup_seconds": warmup, "rows": rows}
    if out is not None:
        fmt.write_json_atomic(out / "kinfu_vs_open3d.json", result)
    return result


def report(result: dict) -> str:
    c = result["config"]
    lines = [f"KinectFusion (this, torch) vs Open3D t.pipelines.slam, {result['size'][0]}x{result['size'][1]}, "
             f"voxel {c['voxel_size'] * 1000:.1f} mm, depth {c['near']}-{c['far']} m; ours warmed up (kernel "
             f"compilation) untimed on 5 frames: " +
             ", ".join(f"{k} {v:.1f} s" for k, v in result["warmup_seconds"].items())]
    for r in result["rows"]:
        o, d = r["ours"], r["open3d"]
        lines.append(f"  {r['scene']} ({r['frames']} frames), {r['volume']}: ours {o['fps']:.2f} frames/s, ATE RMSE "
                     f"{o['ate']['rmse'] * 1000:.2f} mm, {o['lost']} lost, map {o['map_bytes'] / 2 ** 20:.0f} MiB; "
                     f"Open3D {d['fps']:.2f} frames/s, ATE RMSE {d['ate']['rmse'] * 1000:.2f} mm, {d['lost']} lost; "
                     f"fps ratio {r['fps_ratio']:.2f}")
        c_ = r["command"]
        lines.append(f"    command (PNGs read; ours darnn-bench fuse --poses icp --labels gt --volume {r['volume']}, "
                     f"{c_['ours']['frames']} "
                     f"frames): ours {c_['ours']['fps']:.2f} frames/s (steady, after {c_['ours']['warmup_frames']}), "
                     f"ATE RMSE {c_['ours']['ate']['rmse'] * 1000:.2f} mm; Open3D {c_['open3d']['fps']:.2f} frames/s, "
                     f"ATE RMSE {c_['open3d']['ate']['rmse'] * 1000:.2f} mm; fps ratio {c_['fps_ratio']:.2f}")
    return "\n".join(lines)
