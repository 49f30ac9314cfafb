"""Rendering the datasets the benchmarks run on, with scenegen, in one place."""
from __future__ import annotations

from pathlib import Path

from scenegen import gl
from scenegen.config import GeneratorConfig, RenderConfig
from scenegen.dataset import Dataset
from scenegen.layouts import open_dataset
from scenegen.generate import default_workers, render_dataset


def render(out: Path, scenes: int, frames: int, size: tuple[int, int] | None = None, seed: int = 0,
           progress: bool = False, val_scenes: int = 0) -> Dataset:
    """``scenes`` scenes (train + test) and ``val_scenes`` more (val) x ``frames`` frames rendered into ``out``
    (resumed where a render was interrupted), at ``size`` = (width, height) or scenegen's default size, on
    the best headless GL platform, one render worker per core; the dataset opened."""
    render_cfg = RenderConfig(width=size[0], height=size[1]) if size else RenderConfig()
    gen = GeneratorConfig(scenes=scenes, frames=frames, seed=seed, val_scenes=val_scenes, render=render_cfg)
    render_dataset(gen, Path(out), gl.resolve("auto"), default_workers(), progress=progress)
    return open_dataset(out)
