"""A picture of what the depth noise models do (``scenegen noise-preview``): one rendered test frame's clean
depth beside each model's, and where each lost depth or moved it. Import after ``scenegen.gl.activate``."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import noise
from .assets.library import SelectedLibrary, select_assets
from .classes import classes
from .compose import compose_scene
from .config import GeneratorConfig
from .geometry import intrinsics_matrix
from .render import FrameRenderer


def render_frame(width: int, height: int, seed: int, scene: int = 0, frame: int = 0,
                 protocol: str = "shapenet-scene"):
    """(colour (H, W, 3) uint8, clean depth (H, W) metres, K) of one frame as ``scenegen render --protocol``
    makes it."""
    gen = GeneratorConfig.for_protocol(protocol, scenes=max(scene + 1, 2), frames=frame + 1, seed=seed,
                                       render_width=width,
                                       render_height=height, render_depth_noise="none")
    selection = select_assets(list(classes(protocol)), gen.assets, progress=False)
    library = SelectedLibrary(selection, {c.name: c for c in classes(protocol)})
    spec = compose_scene(gen, scene, library)
    K = intrinsics_matrix(*gen.render.intrinsics())
    renderer = FrameRenderer(width, height, K, gen.render.znear, gen.render.zfar)
    renderer.set_scene(spec)
    passes = renderer.render(spec.camera_poses[frame])
    return passes.color, passes.depth, K


def figure(out: Path, width: int = 640, height: int = 480, seed: int = 0, scene: int = 1,
           protocol: str = "shapenet-scene") -> Path:
    """A PNG: the colour and clean depth, then per model its depth and its difference from the clean one
    (grey: no depth; red: missing where there was depth)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colour, clean, K = render_frame(width, height, seed, scene, protocol=protocol)
    models = [m for m in noise.MODELS if m != "none"]
    fig, axes = plt.subplots(2, 1 + len(models), figsize=(4 * (1 + len(models)), 6.2), squeeze=False)
    valid = clean > 0
    lo, hi = (np.percentile(clean[valid], [1, 99]) if valid.any() else (0, 1))
    show = lambda ax, d, title: (ax.imshow(np.where(d > 0, d, np.nan), cmap="viridis", vmin=lo, vmax=hi),  # noqa: E731
                                 ax.set_title(title, fontsize=9), ax.set_axis_off())
    axes[0, 0].imshow(colour)
    axes[0, 0].set_title("colour", fontsize=9)
    axes[0, 0].set_axis_off()
    show(axes[1, 0], clean, "clean depth")
    for j, m in enumerate(models, 1):
        d = noise.apply(m, clean, colour, K, noise.frame_rng(seed, scene, 0))
        show(axes[0, j], d, f"{m} depth")
        err = np.where((d > 0) & valid, (d - clean) * 1000, np.nan)
        ax = axes[1, j]
        im = ax.imshow(err, cmap="coolwarm", vmin=-10, vmax=10)
        lost = valid & (d == 0)
        overlay = np.zeros((*clean.shape, 4))
        overlay[lost] = (0.85, 0.1, 0.1, 1.0)
        ax.imshow(overlay)
        ax.set_title(f"{m} minus clean (mm; red: depth lost, {100 * lost.sum() / max(valid.sum(), 1):.1f}%)", fontsize=9)
        ax.set_axis_off()
        fig.colorbar(im, ax=ax, fraction=0.035)
    fig.tight_layout()
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(out)
    return out
