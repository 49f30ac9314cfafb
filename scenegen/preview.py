"""A contact sheet of asset instances: each class a row, each instance rendered on its own.

Import only after ``scenegen.gl.activate`` (it renders).
"""
from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from .assets.library import SelectedLibrary, Selection
from .compose import PlacedObject, PointLightSpec, SceneSpec, point_light, scale_to_size
from .config import LightConfig
from .geometry import intrinsics_matrix, look_at, make_pose, spherical_to_cartesian
from .render import FrameRenderer


def _lights(centre: np.ndarray, size: float) -> list[PointLightSpec]:
    scale = LightConfig().intensity_scale
    return [point_light(centre, 10.0 * size, np.radians(az), np.radians(el), energy, scale)
            for az, el, energy in ((-40, 50, 3.0), (120, 35, 2.0), (220, 70, 1.5))]


def render_instance(renderer: FrameRenderer, asset) -> np.ndarray:
    """(H, W, 3) uint8 at the renderer's size: the asset at its class size, seen from above the front-left."""
    scale = scale_to_size(asset)
    b = asset.bounds * scale
    size = float(np.ptp(b, axis=0).max())
    centre = np.array([0.0, 0.0, (b[1, 2] - b[0, 2]) / 2])
    eye = centre + spherical_to_cartesian(2.4 * size, np.radians(-60), np.radians(25))
    pose = look_at(eye, centre)
    obj = PlacedObject(1, asset, scale, make_pose(np.eye(3), np.zeros(3)))
    renderer.set_scene(SceneSpec(0, "train", [obj], _lights(centre, size), 0.35, (1.0, 1.0, 1.0), pose[None]))
    return renderer.render(pose).color


def contact_sheet(selection: Selection, specs: dict, per_class: int = 6, tile: int = 160) -> Image.Image:
    """Rows of ``per_class`` instances per class (train ones first, then test), labelled."""
    K = intrinsics_matrix(tile * 1.1, tile * 1.1, (tile - 1) / 2, (tile - 1) / 2)
    renderer = FrameRenderer(tile, tile, K, znear=0.01)
    library = SelectedLibrary(selection, specs)
    names = [n for n in selection.classes]
    label_w = 150
    sheet = Image.new("RGB", (label_w + per_class * tile, len(names) * tile), "white")
    draw = ImageDraw.Draw(sheet)
    try:
        for row, name in enumerate(names):
            chosen = selection.classes[name]
            ids = (chosen.train[: (per_class + 1) // 2] + chosen.test[: per_class // 2])[:per_class]
            draw.text((8, row * tile + tile // 2 - 16), f"{name}\n{chosen.source}\n{len(chosen.train)}+{len(chosen.test)}",
                      fill=(0, 0, 0))
            for col, model_id in enumerate(ids):
                image = render_instance(renderer, library.load(name, model_id))
                sheet.paste(Image.fromarray(image), (label_w + col * tile, row * tile))
                split = "train" if model_id in chosen.train else "test"
                draw.text((label_w + col * tile + 4, row * tile + 4), f"{model_id[:22]} ({split})", fill=(0, 0, 0))
    finally:
        renderer.close()
    return sheet
