"""Render workers: one process, one OpenGL context, many scenes.

Each scene is written into a hidden ``.scene_XXXX.partial`` folder and renamed
into place when complete, so a folder named ``scene_XXXX`` is always whole.
"""
from __future__ import annotations

import ctypes
import logging
import os
import resource
import shutil
import signal
from pathlib import Path

from . import format as fmt
from . import gl, noise
from .allocator import retain_freed_memory
from .assets.library import SelectedLibrary, Selection
from .classes import classes
from .compose import compose_scene, scene_name
from .config import GeneratorConfig
from .geometry import intrinsics_matrix

_state: dict = {}


def partial_dir(root: Path, index: int) -> Path:
    return Path(root) / fmt.SCENES_DIR / f".{scene_name(index)}.partial"


def _die_with_parent() -> None:
    # A killed `scenegen render` must not leave workers finishing scenes behind its back.
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def init_worker(platform: str, config: dict, selection: dict, root: str, queue) -> None:
    """Pool initializer: choose the GL platform, then make this process's single renderer.

    ``selection`` is the main process's ``Selection.to_dict()``: workers never scan asset folders.
    """
    _die_with_parent()
    retain_freed_memory()  # each frame's planes (noise, PNG rows) would otherwise page-fault anew
    logging.basicConfig(level=logging.ERROR)  # the main process already warned about every asset
    gl.activate(platform)
    from .render import FrameRenderer  # imports pyrender, after the platform is set

    cfg = GeneratorConfig.from_dict(config)
    K = intrinsics_matrix(*cfg.render.intrinsics())
    _state.update(
        config=cfg, K=K, root=Path(root), queue=queue,
        library=SelectedLibrary(Selection.from_dict(selection), {c.name: c for c in classes(cfg.protocol)}),
        renderer=FrameRenderer(cfg.render.width, cfg.render.height, K, cfg.render.znear, cfg.render.zfar),
    )
    if queue is not None:
        queue.put(0)  # ready (no frame yet): the main process's stall clock starts counting silence from here


def rss_bytes() -> int:
    """Resident memory of this process (Linux), 0 where unknown."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def cpu_seconds() -> float:
    """User and system CPU seconds of this process so far, all its threads (llvmpipe's included)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def render_scene(index: int, write: bool = True) -> dict:
    """Compose, render and (with ``write``) store scene ``index``.

    Returns {"index", "frames", "rss", "pid", "cpu_s"}: frames rendered, this worker's resident memory
    afterwards, its process id, and the CPU seconds the scene took it (a machine whose speed drifts moves
    these less than wall time). ``write=False`` renders the same passes and skips PNG encoding and every
    file: the bare loop of the speed benchmark.
    """
    cpu0 = cpu_seconds()
    cfg: GeneratorConfig = _state["config"]
    root: Path = _state["root"]
    spec = compose_scene(cfg, index, _state["library"])
    tmp = partial_dir(root, index)
    if write:
        if tmp.exists():  # the leftover of an interrupted run is redone from scratch
            shutil.rmtree(tmp)
        for name in fmt.PASSES:
            (tmp / name).mkdir(parents=True)
    renderer = _state["renderer"]
    renderer.set_scene(spec)
    level = cfg.render.png_compression
    model = cfg.render.depth_noise
    keep_clean = write and model != "none" and cfg.render.keep_clean_depth
    if keep_clean:
        (tmp / fmt.CLEAN_DEPTH).mkdir()
    for i, pose in enumerate(spec.camera_poses):
        passes = renderer.render(pose)
        # the noise draws from its own stream: every other pass is the same with or without it
        depth = noise.apply(model, passes.depth, passes.color, _state["K"], noise.frame_rng(cfg.seed, index, i))
        if write:
            fmt.write_png(fmt.frame_file(tmp, "color", i), passes.color, level)
            fmt.write_png(fmt.frame_file(tmp, "depth", i), fmt.encode_depth(depth), level)
            if keep_clean:
                fmt.write_png(fmt.frame_file(tmp, fmt.CLEAN_DEPTH, i), fmt.encode_depth(passes.depth), level)
            fmt.write_png(fmt.frame_file(tmp, "label", i), passes.label, level)
            fmt.write_png(fmt.frame_file(tmp, "instance", i), passes.instance, level)
        if _state["queue"] is not None:
            _state["queue"].put(1)
    if write:
        from .usd import write_scene_usd  # pxr loads in the workers only, not in every scenegen command

        fmt.write_json_atomic(tmp / fmt.SCENE_FILE, fmt.scene_record(spec))
        write_scene_usd(tmp / fmt.USD_FILE, spec, _state["K"], cfg.render.width, cfg.render.height)
        os.rename(tmp, fmt.scene_dir(root, scene_name(index)))
    return {"index": index, "frames": len(spec.camera_poses), "rss": rss_bytes(), "pid": os.getpid(),
            "cpu_s": cpu_seconds() - cpu0}
