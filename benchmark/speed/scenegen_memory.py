"""Does a render worker's memory stay flat? Resident size sampled while rendering.

Two runs in one process with one renderer, as a `scenegen render` worker has:
one scene rendered for many frames (what a leak per render call would show),
then many scenes with a few frames each (what a leak per scene would show).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from scenegen import gl
from scenegen.assets import ProceduralLibrary
from scenegen.compose import compose_scene
from scenegen.config import GeneratorConfig, RenderConfig
from scenegen.geometry import intrinsics_matrix
from scenegen.worker import rss_bytes


@dataclass
class MemoryConfig:
    frames: int = 3000  # of one scene
    scenes: int = 300  # each rendered for frames_per_scene frames
    frames_per_scene: int = 5
    width: int = 160
    height: int = 120
    samples: int = 10
    gl: str = "auto"


def run(cfg: MemoryConfig, out: Path | None = None) -> dict:
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    gl.activate(gl.resolve(cfg.gl))
    from scenegen.render import FrameRenderer

    gen = GeneratorConfig(scenes=cfg.scenes, frames=max(cfg.frames, cfg.frames_per_scene),
                          render=RenderConfig(width=cfg.width, height=cfg.height))
    renderer = FrameRenderer(cfg.width, cfg.height, intrinsics_matrix(*gen.render.intrinsics()))
    library = ProceduralLibrary()
    mib = lambda: round(rss_bytes() / 2**20, 1)  # noqa: E731

    one_scene = []
    spec = compose_scene(gen, 0, library)
    renderer.set_scene(spec)
    for i in range(cfg.frames):
        renderer.render(spec.camera_poses[i])
        if i % max(1, cfg.frames // cfg.samples) == 0 or i == cfg.frames - 1:
            one_scene.append((i + 1, mib()))
    many_scenes = []
    for k in range(cfg.scenes):
        spec = compose_scene(gen, k, library)
        renderer.set_scene(spec)
        for pose in spec.camera_poses[: cfg.frames_per_scene]:
            renderer.render(pose)
        if k % max(1, cfg.scenes // cfg.samples) == 0 or k == cfg.scenes - 1:
            many_scenes.append((k + 1, mib()))
    result = {"config": asdict(cfg), "one_scene_frames_rss_mib": one_scene, "many_scenes_rss_mib": many_scenes}
    if out is not None:
        (out / "scenegen_memory.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def report(result: dict) -> str:
    c = result["config"]
    fmt = lambda pairs: ", ".join(f"{n}: {v:.0f}" for n, v in pairs)  # noqa: E731
    return "\n".join([
        f"render worker memory (MiB) at {c['width']}x{c['height']}",
        f"  one scene, after N frames: {fmt(result['one_scene_frames_rss_mib'])}",
        f"  after N scenes of {c['frames_per_scene']} frames: {fmt(result['many_scenes_rss_mib'])}",
    ])
